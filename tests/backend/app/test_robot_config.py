"""The control process checks the same limits the mapper checked the prescription against."""

from __future__ import annotations

from pathlib import Path

from backend.app.robot_config import control_config
from backend.app.settings import Settings


def test_simulated_arm_limits_match_the_mappers(tmp_path: Path) -> None:
    settings = Settings(
        data_dir=tmp_path, torque_peak_nm=22.0, torque_continuous_nm=9.0, kp_max_nm_per_rad=300.0
    )
    limits = control_config(settings).limits
    motor = settings.motor_limits()[0]
    assert limits.tau_max_nm == (motor.torque_limit_nm, motor.torque_limit_nm) == (9.0, 9.0)
    assert limits.kp_max_nm_per_rad == (300.0, 300.0)
    assert limits.kd_max_nms_per_rad == (motor.kd_max_nms_per_rad,) * 2
    assert limits.force_max_n == settings.clinic_force_max_n
    assert (limits.q_min_rad, limits.q_max_rad) == (
        settings.geometry().q_min_rad,
        settings.geometry().q_max_rad,
    )
