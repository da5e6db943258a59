"""The commissioning file is checked when the settings are built: a bad file stops the service
with a message that names the field, what is wrong with it and the value found."""

from __future__ import annotations

import copy
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from backend.app.commissioning import CommissioningError, read_commissioning
from backend.app.robot_config import control_config
from backend.app.settings import RobotMode, Settings
from backend.control import CanArmConfig

EXAMPLE = Path(__file__).resolve().parents[3] / "hardware" / "pi" / "commissioning.example.json"


def _file(tmp_path: Path, change: Callable[[dict[str, Any]], object]) -> Path:
    data = json.loads(EXAMPLE.read_text())
    data = copy.deepcopy(data)
    change(data)
    path = tmp_path / "commissioning.json"
    path.write_text(json.dumps(data))
    return path


def _settings(tmp_path: Path, path: Path) -> Settings:
    return Settings(
        robot=RobotMode.CAN, commissioning_file=path, secret_key="x" * 48, data_dir=tmp_path
    )


def test_a_bad_sign_stops_the_settings_naming_the_joint_and_the_field(tmp_path: Path) -> None:
    path = _file(tmp_path, lambda d: d["calibration"][1].update(sign=2))
    with pytest.raises(ValidationError) as info:
        _settings(tmp_path, path)
    message = str(info.value)
    assert f"REHAB_COMMISSIONING_FILE {path}: calibration[1].sign: Input should be 1 or -1" in (
        message
    )
    assert "(found 2)" in message


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda d: d["limits"].update(tau_max_nm=[-1.0, 24.0]),
            "limits.tau_max_nm[0]: Input should be greater than 0 (found -1.0)",
        ),
        (lambda d: d["limits"].pop("force_max_n"), "limits.force_max_n: Field required"),
        (
            lambda d: d.update(homing_reference=[0.0, 0.0]),
            "homing_reference: unknown field (a typo?)",
        ),
        (
            lambda d: d["limits"].update(q_min_rad=[2.0, 0.0]),
            "limits: q_min_rad must be below q_max_rad for joint 1",
        ),
        (lambda d: d["calibration"].pop(), "calibration[1]: Field required"),
        (
            lambda d: d["calibration"][1].update(motor_id=1),
            "calibration: the two joints need different motor IDs, both are 1",
        ),
        (
            lambda d: d["calibration"][0].update(offset_rad="NaN"),
            "calibration[0].offset_rad: Input should be a finite number (found 'NaN')",
        ),
        (
            lambda d: d["calibration"][0].pop("offset_rad"),
            "calibration[0].offset_rad: Field required",
        ),
    ],
)
def test_each_problem_names_its_field(
    tmp_path: Path, change: Callable[[dict[str, Any]], object], expected: str
) -> None:
    path = _file(tmp_path, change)
    with pytest.raises(CommissioningError, match=re.escape(f"{path}: {expected}")):
        read_commissioning(path)


def test_a_file_that_is_not_json_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "commissioning.json"
    path.write_text('{"calibration": [,]}')
    with pytest.raises(CommissioningError, match="not valid JSON"):
        read_commissioning(path)


def test_the_checked_file_reaches_the_control_process_as_typed_configs(tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["calibration"][1].update(offset_rad=0.25)
        d["homing_reference_rad"] = [0.1, -0.2]
        d["limits"].update(force_max_n=80.0, endpoint_speed_max_m_per_s=0.3)

    settings = _settings(tmp_path, _file(tmp_path, change))
    assert settings.commissioning is not None
    config = control_config(settings)
    assert isinstance(config.arm, CanArmConfig)
    shoulder, elbow = config.arm.calibration.joints
    assert (shoulder.motor_id, shoulder.sign, shoulder.name) == (1, 1, "shoulder")
    assert (elbow.motor_id, elbow.sign, elbow.offset_rad) == (2, -1, 0.25)
    assert config.supervisor.calibration_reference_rad == (0.1, -0.2)
    assert config.limits.force_max_n == 80.0
    assert config.limits.endpoint_speed_max_m_per_s == 0.3
    assert config.limits.kd_max_nms_per_rad == (5.0, 5.0)


def test_the_simulator_does_not_read_a_commissioning_file(tmp_path: Path) -> None:
    settings = Settings(commissioning_file=tmp_path / "absent.json", data_dir=tmp_path)
    assert settings.commissioning is None
    assert control_config(settings).limits.force_max_n == settings.clinic_force_max_n
