"""The Raspberry Pi files: the example commissioning file is accepted by the service's start-up
path, the systemd units bring the bus up as AK70-10.md says, and (on the robot only) both
motors answer on can0."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from backend.app.robot_config import control_config
from backend.app.settings import RobotMode, Settings
from backend.control import CanArmConfig

PI = Path(__file__).resolve().parents[2] / "hardware" / "pi"


def _unit(name: str) -> dict[tuple[str, str], list[str]]:
    """A systemd unit as (section, key) -> every value (keys like ExecStart may repeat)."""
    out: dict[tuple[str, str], list[str]] = {}
    section = ""
    for raw in (PI / name).read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault((section, key), []).append(value)
    return out


def test_example_commissioning_file_builds_the_real_arm_config(tmp_path: Path) -> None:
    settings = Settings(
        robot=RobotMode.CAN,
        commissioning_file=PI / "commissioning.example.json",
        secret_key="x" * 48,
        data_dir=tmp_path,
    )
    config = control_config(settings)
    assert isinstance(config.arm, CanArmConfig)
    joints = config.arm.calibration.joints
    assert [j.motor_id for j in joints] == [1, 2]
    assert [j.sign for j in joints] == [1, -1]
    assert config.arm.channel == "can0"
    assert config.arm.interface == "socketcan"
    data = json.loads((PI / "commissioning.example.json").read_text())
    assert config.limits.tau_max_nm == tuple(data["limits"]["tau_max_nm"])
    assert config.limits.q_max_rad[0] == pytest.approx(math.pi / 2)
    assert config.supervisor.calibration_reference_rad == (0.0, 0.0)


def test_real_bus_refuses_to_start_without_commissioning(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="REHAB_COMMISSIONING_FILE"):
        Settings(robot=RobotMode.CAN, secret_key="x" * 48, data_dir=tmp_path)


def test_can_unit_brings_the_bus_up_at_1_mbit_with_bus_off_restart() -> None:
    unit = _unit("rehab-can@.service")
    starts = " ; ".join(unit[("Service", "ExecStart")])
    assert "type can bitrate 1000000 restart-ms 100" in starts
    overlays = (PI / "config.txt").read_text()
    assert "mcp2515-can0,oscillator=16000000,interrupt=25" in overlays


def test_service_unit_runs_the_real_arm_with_secrets_outside_the_unit() -> None:
    unit = _unit("rehab.service")
    env = unit[("Service", "Environment")]
    assert "REHAB_ROBOT=can" in env
    assert "REHAB_COMMISSIONING_FILE=/etc/rehab/commissioning.json" in env
    assert not any("SECRET" in e or "PASSWORD" in e for e in env)
    assert unit[("Service", "EnvironmentFile")] == ["/etc/rehab/secrets.env"]
    assert unit[("Unit", "Requires")] == ["rehab-can@can0.service"]


@pytest.mark.hardware
def test_both_motors_answer_on_can0() -> None:
    """On the robot: motors powered, arm free. Sends zero commands only (no motor mode)."""
    from hardware.can_driver import BusConfig, MotorBus, MotorConfig

    with MotorBus.open(
        BusConfig(interface="socketcan", channel="can0"),
        [MotorConfig(motor_id=1), MotorConfig(motor_id=2)],
    ) as bus:
        result = bus.zero_command()
        assert result.all_replied, result.faults
        assert not result.faults
