"""The control loop's state estimate (backend.control.estimator) against the arm model's numpy
definitions: p = FK(q), ṗ = J q̇, F = J⁻ᵀ τ without a sensor, the sensor's force with one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from backend.control import ArmReading, ForceSource, estimate_state
from hardware.arm import DEFAULT_GEOMETRY, forward_kinematics, jacobian

GEOM = DEFAULT_GEOMETRY
_angle = st.floats(-math.pi, math.pi)
_rate = st.floats(-5.0, 5.0)
_torque = st.floats(-25.0, 25.0)


def _reading(
    q: tuple[float, float],
    qd: tuple[float, float] = (0.0, 0.0),
    tau: tuple[float, float] = (0.0, 0.0),
    force: tuple[float, float] | None = None,
) -> ArmReading:
    return ArmReading(
        t_monotonic_s=1.5,
        q_rad=q,
        qd_rad_per_s=qd,
        tau_nm=tau,
        fresh=(True, False),
        valid=(True, True),
        temperature_c=(None, None),
        force_sensor_n=force,
        faults=(),
    )


@given(q1=_angle, q2=_angle, qd1=_rate, qd2=_rate, tau1=_torque, tau2=_torque)
def test_estimate_is_the_arm_models_kinematics_and_statics(
    q1: float, q2: float, qd1: float, qd2: float, tau1: float, tau2: float
) -> None:
    s = estimate_state(GEOM, _reading((q1, q2), (qd1, qd2), (tau1, tau2)))
    q = np.array([q1, q2])
    j = jacobian(GEOM, q)
    assert s.p_m == pytest.approx(forward_kinematics(GEOM, q).tolist(), abs=1e-12)
    assert s.pd_m_per_s == pytest.approx((j @ [qd1, qd2]).tolist(), abs=1e-12)
    assert (s.t_monotonic_s, s.q_rad, s.qd_rad_per_s, s.tau_nm) == (
        1.5,
        (q1, q2),
        (qd1, qd2),
        (tau1, tau2),
    )
    assert s.valid
    assert not s.fresh
    if abs(np.linalg.det(j)) > 2e-4:  # clear of the singular band
        assert s.force_source is ForceSource.JOINT_TORQUE
        expected = np.linalg.solve(j.T, [tau1, tau2])
        assert s.force_n == pytest.approx(expected.tolist(), rel=1e-9, abs=1e-9)


def test_singular_pose_has_no_torque_force_and_a_sensor_wins() -> None:
    q_singular = (0.3, 0.3 + math.pi / 2)  # theta1 - theta2 = -90°: the links are aligned
    s = estimate_state(GEOM, _reading(q_singular, tau=(1.0, 2.0)))
    assert s.force_source is ForceSource.NONE
    assert all(math.isnan(f) for f in s.force_n)
    s = estimate_state(GEOM, _reading(q_singular, tau=(1.0, 2.0), force=(3.0, -4.0)))
    assert s.force_source is ForceSource.SENSOR
    assert s.force_n == (3.0, -4.0)
