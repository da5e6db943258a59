"""The control process's typed configuration from the service's settings (layer: backend app,
the robot port's start-up).

The one place that turns :class:`~backend.app.settings.Settings` (and, on the real arm, the
commissioning file they validated: :mod:`backend.app.commissioning`) into the control process's
config dataclasses (:mod:`backend.control.config`).
"""

from __future__ import annotations

import dataclasses

from backend.app.commissioning import Commissioning
from backend.app.settings import RobotMode, Settings
from backend.control.config import (
    ArmCalibration,
    CanArmConfig,
    ControlConfig,
    DeviceEStopConfig,
    JointCalibration,
    LoopConfig,
    SafetyLimits,
    SimArmConfig,
    SupervisorConfig,
)
from hardware.gpio_estop import Wiring

__all__ = ["arm_calibration", "control_config", "device_estop", "safety_limits"]


def control_config(settings: Settings) -> ControlConfig:
    """The control process's configuration from the settings (and the commissioning file).

    Raises:
        ValueError: robot=can without a validated commissioning file (the settings refuse it
            when they are built, so this means the settings were built around their checks).
    """
    geometry = settings.geometry()
    supervisor = SupervisorConfig(
        # 10 missed heartbeats, at least 1 s: a busy service (many requests on one process)
        # must not look dead; a dead one is noticed at once (the control process watches it).
        heartbeat_timeout_s=max(1.0, 10 * settings.control_heartbeat_period_s)
    )
    loop = LoopConfig(rate_hz=settings.control_rate_hz)
    if settings.robot is RobotMode.SIM:
        if settings.sim_tolerate_stalls:
            supervisor = dataclasses.replace(
                supervisor,
                max_cycle_gap_s=1.0,
                max_consecutive_overruns=10**9,
                overrun_share_max=1.0,
            )
        # The control process checks the same actuator limits the mapper checked the
        # prescription against (on the real arm they come from the commissioning file).
        motor = settings.motor_limits()[0]
        limits = SafetyLimits(
            tau_max_nm=(motor.torque_limit_nm, motor.torque_limit_nm),
            kp_max_nm_per_rad=(motor.kp_max_nm_per_rad, motor.kp_max_nm_per_rad),
            kd_max_nms_per_rad=(motor.kd_max_nms_per_rad, motor.kd_max_nms_per_rad),
            q_min_rad=geometry.q_min_rad,
            q_max_rad=geometry.q_max_rad,
            force_max_n=settings.clinic_force_max_n,
        )
        return ControlConfig(
            arm=SimArmConfig(), geometry=geometry, limits=limits, supervisor=supervisor, loop=loop
        )
    commissioning = settings.commissioning
    if commissioning is None:
        raise ValueError("robot=can needs the validated commissioning file (Settings)")
    arm = CanArmConfig(
        interface=settings.can_interface,
        channel=settings.can_channel,
        calibration=arm_calibration(commissioning),
    )
    # Homing: calibration is confirmed only at the reference pose (hardware/pi/README.md).
    supervisor = dataclasses.replace(
        supervisor, calibration_reference_rad=commissioning.homing_reference_rad
    )
    return ControlConfig(
        arm=arm,
        geometry=geometry,
        limits=safety_limits(commissioning),
        supervisor=supervisor,
        loop=loop,
        device_estop=device_estop(commissioning),
    )


def device_estop(commissioning: Commissioning) -> DeviceEStopConfig | None:
    """The e-stop button on the robot the file describes (None: it has none)."""
    button = commissioning.device_estop
    if button is None:
        return None
    return DeviceEStopConfig(
        pin_bcm=button.pin_bcm,
        wiring=Wiring(button.wiring),
        internal_pull=button.internal_pull,
        debounce_s=button.debounce_s,
    )


def arm_calibration(commissioning: Commissioning) -> ArmCalibration:
    """The two joints' calibration the file holds."""
    first, second = (
        JointCalibration(motor_id=j.motor_id, sign=j.sign, offset_rad=j.offset_rad, name=j.name)
        for j in commissioning.calibration
    )
    return ArmCalibration(joints=(first, second))


def safety_limits(commissioning: Commissioning) -> SafetyLimits:
    """The clinic's limits the file holds."""
    lim = commissioning.limits
    return SafetyLimits(
        tau_max_nm=lim.tau_max_nm,
        kp_max_nm_per_rad=lim.kp_max_nm_per_rad,
        kd_max_nms_per_rad=lim.kd_max_nms_per_rad,
        q_min_rad=lim.q_min_rad,
        q_max_rad=lim.q_max_rad,
        endpoint_speed_max_m_per_s=lim.endpoint_speed_max_m_per_s,
        force_max_n=lim.force_max_n,
    )
