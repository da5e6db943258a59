"""Tests of the simulated six-axis force/torque sensor (hardware.sim.ft_sensor)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hardware.arm import forward_kinematics
from hardware.sim.ft_sensor import FtSensor, FtSensorParams
from hardware.sim.plant import ArmPlant, PlantParams, settle

NOISELESS = FtSensorParams(force_noise_std_n=(0.0, 0.0, 0.0), torque_noise_std_nm=(0.0, 0.0, 0.0))


def test_sensor_reads_the_force_of_the_arm_on_the_sensor() -> None:
    wrench = FtSensor(NOISELESS).measure([2.0, -1.0])
    assert wrench.force_n.tolist() == [-2.0, 1.0, 0.0]
    assert wrench.torque_nm.tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="read-only"):
        wrench.force_n[0] = 1.0


def test_mount_yaw_and_pin_height() -> None:
    params = dataclasses.replace(NOISELESS, mount_yaw_rad=math.pi / 2, pin_height_m=0.05)
    wrench = FtSensor(params).measure([0.0, -3.0])  # arm pushes the sensor along +Y (base)
    assert wrench.force_n == pytest.approx([3.0, 0.0, 0.0], abs=1e-12)  # = sensor +x
    # the planar force 5 cm above the origin makes a moment r x F = (0, h Fx, 0)
    assert wrench.torque_nm == pytest.approx([0.0, 0.05 * 3.0, 0.0], abs=1e-12)


def test_seeded_sensor_is_deterministic() -> None:
    def readings(seed: int) -> np.ndarray:
        sensor = FtSensor(seed=seed)
        return np.array([sensor.measure([1.0, 2.0]).force_n for _ in range(20)])

    assert np.array_equal(readings(7), readings(7))
    assert not np.array_equal(readings(7), readings(8))


def test_noise_and_bias_statistics_are_as_configured() -> None:
    params = FtSensorParams(
        force_noise_std_n=(0.1, 0.2, 0.3),
        torque_noise_std_nm=(0.01, 0.02, 0.03),
        force_bias_n=(0.5, -0.5, 1.0),
        torque_bias_nm=(0.0, 0.1, 0.0),
    )
    sensor = FtSensor(params, seed=42)
    n = 4000
    readings = [sensor.measure([1.0, 0.0]) for _ in range(n)]
    forces = np.array([w.force_n for w in readings])
    torques = np.array([w.torque_nm for w in readings])
    f_std, t_std = np.array(params.force_noise_std_n), np.array(params.torque_noise_std_nm)
    assert np.allclose(forces.std(axis=0), f_std, rtol=0.1)
    assert np.allclose(torques.std(axis=0), t_std, rtol=0.1)
    expected_f = np.array([-1.0, 0.0, 0.0]) + params.force_bias_n
    assert np.all(np.abs(forces.mean(axis=0) - expected_f) < 5 * f_std / math.sqrt(n))
    assert np.all(np.abs(torques.mean(axis=0) - params.torque_bias_nm) < 5 * t_std / math.sqrt(n))


def test_sensor_reads_the_rig_pin_force_from_the_plant() -> None:
    q0 = np.zeros(2)
    plant = ArmPlant(dataclasses.replace(PlantParams(), viscous_nm_s_per_rad=(0.1, 0.1)), q_rad=q0)
    plant.pin_endpoint(forward_kinematics(plant.params.geometry, q0))
    # Motor 2 pushes the endpoint towards -X (theta2 CCW), the arm presses on the sensor.
    state = settle(plant, lambda t, q, qd: np.array([0.0, 0.48]))
    wrench = FtSensor(NOISELESS).read(state)
    l2 = plant.params.geometry.l2_m
    assert wrench.force_n == pytest.approx([-0.48 / l2, 0.0, 0.0], abs=1e-5)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"force_noise_std_n": (-0.1, 0.0, 0.0)}, "force_noise_std_n must be non-negative"),
        ({"torque_bias_nm": (math.nan, 0.0, 0.0)}, "torque_bias_nm must be three finite"),
        ({"force_bias_n": (0.0, 0.0)}, "force_bias_n must be three finite"),
        ({"mount_yaw_rad": math.inf}, "mount_yaw_rad must be finite"),
    ],
)
def test_params_reject_bad_values(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(FtSensorParams(), **changes)  # type: ignore[arg-type]


def test_measure_rejects_bad_forces() -> None:
    sensor = FtSensor()
    with pytest.raises(ValueError, match="force_on_arm_n must be finite with shape"):
        sensor.measure([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="force_on_arm_n must be finite with shape"):
        sensor.measure([math.nan, 0.0])


def test_planar_reading_is_the_full_readings_force() -> None:
    params = FtSensorParams(
        force_noise_std_n=(0.1, 0.2, 0.3),
        force_bias_n=(0.5, -0.5, 1.0),
        mount_yaw_rad=0.3,
        pin_height_m=0.02,
    )
    full, planar = FtSensor(params, seed=5), FtSensor(params, seed=5)
    for f in [(1.0, 2.0), (-3.5, 0.25), (0.0, 0.0)]:
        w = full.measure(f)
        assert planar.measure_planar_n(f) == (w.force_n[0], w.force_n[1])
    with pytest.raises(ValueError, match="force_on_arm_n must be finite with shape"):
        planar.measure_planar_n((math.inf, 0.0))
