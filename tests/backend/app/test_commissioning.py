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
from backend.app.robot import ControlRobot
from backend.app.robot_config import control_config
from backend.app.settings import RobotMode, Settings
from backend.control import CanArmConfig
from backend.control.config import DeviceEStopConfig
from hardware.gpio_estop import Wiring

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
        (
            lambda d: d["device_estop"].update(pin_bcm=8),
            "device_estop.pin_bcm: GPIO 8 is taken (SPI0 CE0: the PiCAN2 Duo's first CAN "
            "controller): wire the button to another, e.g. 17",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm=25),
            "device_estop.pin_bcm: GPIO 25 is taken (the PiCAN2 Duo's interrupt line of can0",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm=1),
            "device_estop.pin_bcm: GPIO 1 is taken (reserved for the HAT's identification",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm=40),
            "device_estop.pin_bcm: GPIO 40 is not on the Pi's 40-pin header (GPIO 2…27, BCM "
            "numbering)",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm="17"),
            "device_estop.pin_bcm: Input should be a valid integer (found '17')",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm=17.0),
            "device_estop.pin_bcm: Input should be a valid integer (found 17.0)",
        ),
        (
            lambda d: d["device_estop"].update(wiring="normally_open"),
            "device_estop.wiring: Input should be 'nc_to_ground' or 'nc_to_3v3' "
            "(found 'normally_open')",
        ),
        (
            lambda d: d["device_estop"].update(debounce_s=0.5),
            "device_estop.debounce_s: Input should be less than or equal to 0.1 (found 0.5)",
        ),
        (
            lambda d: d["device_estop"].update(pin_bcm=3, wiring="nc_to_3v3"),
            "device_estop: GPIO 3 has a fixed pull-up on the Pi, so a contact to 3.3 V could "
            "never read open: use wiring nc_to_ground, or another GPIO",
        ),
        (
            lambda d: d["device_estop"].update(pin=17),
            "device_estop.pin: unknown field (a typo?)",
        ),
        (lambda d: d["device_estop"].pop("pin_bcm"), "device_estop.pin_bcm: Field required"),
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
    assert config.device_estop == DeviceEStopConfig(
        pin_bcm=17, wiring=Wiring.NC_TO_GROUND, internal_pull=True, debounce_s=0.02
    )
    # every session's recording names it among the versions
    assert ControlRobot(settings).versions()["device_estop"] == (
        "GPIO 17, nc_to_ground, internal pull, release debounce 0.02 s"
    )


def test_the_device_estop_fields_have_defaults_and_absent_means_none(tmp_path: Path) -> None:
    only_pin = _settings(
        tmp_path, _file(tmp_path, lambda d: d.update(device_estop={"pin_bcm": 22}))
    )
    assert control_config(only_pin).device_estop == DeviceEStopConfig(pin_bcm=22)
    pulled_down = _settings(
        tmp_path,
        _file(
            tmp_path,
            lambda d: d.update(
                device_estop={"pin_bcm": 2, "wiring": "nc_to_ground", "internal_pull": False}
            ),
        ),
    )
    assert control_config(pulled_down).device_estop == DeviceEStopConfig(
        pin_bcm=2, internal_pull=False
    )
    absent = _settings(tmp_path, _file(tmp_path, lambda d: d.pop("device_estop")))
    assert control_config(absent).device_estop is None


def test_the_simulator_does_not_read_a_commissioning_file(tmp_path: Path) -> None:
    settings = Settings(commissioning_file=tmp_path / "absent.json", data_dir=tmp_path)
    assert settings.commissioning is None
    assert control_config(settings).limits.force_max_n == settings.clinic_force_max_n
    assert control_config(settings).device_estop is None  # the simulator has no button
    assert ControlRobot(settings).versions()["device_estop"] == "none"
