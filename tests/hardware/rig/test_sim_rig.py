"""The simulated rig: carriage, pin and F/T sensor on the plant, through the real driver."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from hardware.can_driver import MotorCommand
from hardware.rig.sim import SimRigConfig, SimulatedRig
from hardware.sim import FtSensorParams, PlantParams

QUIET = FtSensorParams(force_noise_std_n=(0.0, 0.0, 0.0), torque_noise_std_nm=(0.0, 0.0, 0.0))


@pytest.fixture
def rig() -> Iterator[SimulatedRig]:
    r = SimulatedRig(SimRigConfig(sensor=QUIET, carriage_speed_m_per_s=0.02))
    yield r
    r.close()


def test_carriage_moves_at_constant_speed_and_carries_the_pin(rig: SimulatedRig) -> None:
    rig.mount((0.0, 0.0), (1.0, 0.0))
    p0 = np.array(rig.plant.state.p_m)
    rig.actuator.move_to(0.004)
    rig.advance(0.1)
    assert rig.actuator.moving
    assert rig.actuator.position_m == pytest.approx(0.002, abs=1e-6)
    rig.advance(0.2)
    assert not rig.actuator.moving
    assert rig.actuator.position_m == 0.004
    # motors limp: the endpoint follows the pin
    assert np.array(rig.plant.state.p_m) - p0 == pytest.approx([0.004, 0.0], abs=2e-5)
    with pytest.raises(ValueError, match="travel"):
        rig.actuator.move_to(0.5)


def test_sensor_reads_the_force_the_arm_applies_to_it(rig: SimulatedRig) -> None:
    """Joint 1 held stiffly by the motor's PD law; pushing the endpoint +Y loads the sensor -Y."""
    rig.mount((0.0, 0.0), (0.0, 1.0))
    rig.driver.enable()
    kp = 100.0
    cmd = {1: MotorCommand(0.0, 0.0, kp, 2.0, 0.0), 2: MotorCommand(0.0, 0.0, kp, 1.0, 0.0)}
    rig.actuator.move_to(0.010)
    for _ in range(400):  # 0.8 s at 500 Hz
        result = rig.driver.cycle(cmd)
        assert result.ok
        rig.advance(0.002)
    fx, fy = rig.sensor.planar_force_on_sensor_base_n()
    # joint 1 turns by ~asin(0.01/0.275); the holding force is about kp * dq / l1
    dq = math.asin(0.010 / 0.275)
    assert fy == pytest.approx(-kp * dq / 0.275, rel=0.03)
    assert abs(fx) < 0.05 * abs(fy)
    assert rig.sensor.read().time_s == pytest.approx(rig.time_s)


def test_mount_resets_the_pose_and_keeps_time_running(rig: SimulatedRig) -> None:
    rig.mount((0.0, 0.0), (1.0, 0.0))
    rig.advance(0.01)
    t = rig.time_s
    rig.mount((math.radians(30), math.radians(30)), (0.0, 2.0))
    assert rig.time_s == t
    assert np.array(rig.plant.state.q_rad) == pytest.approx([math.radians(30)] * 2)
    assert [tw.state.q_rad for tw in rig.twins.twins.values()] == pytest.approx(
        [math.radians(30)] * 2
    )
    assert rig.actuator.position_m == 0.0
    meta = rig.metadata()
    assert meta["kind"] == "simulated"


def test_stiffer_pin_is_a_config_choice() -> None:
    r = SimulatedRig(SimRigConfig(plant=PlantParams(pin_stiffness_n_per_m=2e6)))
    try:
        r.mount((0.0, 0.0), (1.0, 0.0))
        r.advance(0.01)
        assert np.all(np.isfinite(r.plant.state.q_rad))
    finally:
        r.close()
