"""The compensated method's law and feasibility (pure: no simulator).

The closed loop on the non-ideal simulated rig is in ``test_identification.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.stiffness import Method, map_stiffness, stiffness_matrix, target_torque_nm
from backend.stiffness.compensated import (
    CompensatedLaw,
    JointTransmission,
    Transmission,
    compensated_feedforward_nm,
    compensated_torque_nm,
    friction_feedforward_nm,
    link_angle_estimate,
    map_compensated,
    motor_side_stiffness,
)
from backend.stiffness.limits import LimitKind
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import jacobian

Q30 = np.radians([30.0, 30.0])
SOFT = Transmission(
    (
        JointTransmission(1.0 / 600.0, 0.004, 0.5, 0.05),
        JointTransmission(1.0 / 400.0, 0.004, 0.5, 0.05),
    )
)


def test_the_motor_side_stiffness_in_series_with_the_compliance_is_the_link_stiffness() -> None:
    j = jacobian(G, np.radians([20.0, 50.0]))
    kq = j.T @ np.array([[1500.0, 300.0], [300.0, 2500.0]]) @ j
    c = SOFT.compliance_rad_per_nm
    km = motor_side_stiffness(kq, c)
    # series: the compliances add
    assert np.linalg.inv(np.linalg.inv(km) + np.diag(c)) == pytest.approx(kq, rel=1e-12)
    assert np.allclose(km, km.T)


def test_the_link_estimate_solves_the_deflection_equation_and_the_law_is_the_target_there() -> None:
    k = stiffness_matrix(3000.0, 1000.0)
    rng = np.random.default_rng(3)
    q_m = Q30 + rng.uniform(-0.15, 0.15, size=(50, 2))
    c = SOFT.compliance_rad_per_nm
    q = link_angle_estimate(G, k, Q30, c, q_m)
    tau = target_torque_nm(G, k, Q30, q)
    assert np.max(np.abs(q + c * tau - q_m)) < 1e-10
    assert compensated_torque_nm(G, k, Q30, c, q_m) == pytest.approx(tau, abs=1e-12)
    # the restoring torque winds the transmission up against the push: the link is displaced
    # further than the motor (which is why the motor must be stiffer than the target)
    further = np.linalg.norm(q - Q30, axis=1) > np.linalg.norm(q_m - Q30, axis=1)
    assert further.all()


def test_a_rigid_transmission_gives_the_hybrid_law() -> None:
    k = stiffness_matrix(2000.0, 2000.0)
    rigid = Transmission.rigid()
    q_m = Q30 + np.array([0.05, -0.08])
    kp = np.array([151.25, 115.2])
    ff = compensated_feedforward_nm(G, k, Q30, kp, rigid.compliance_rad_per_nm, q_m)
    assert ff == pytest.approx(target_torque_nm(G, k, Q30, q_m) - kp * (Q30 - q_m), abs=1e-12)
    m = map_compensated(G, Q30, k, (0.0, 0.03), rigid)
    hybrid = map_stiffness(G, Q30, k, (0.0, 0.03), Method.HYBRID)
    assert m.feasible
    assert m.kp_nm_per_rad == pytest.approx(hybrid.k_theta_nm_per_rad, rel=1e-12)


def test_the_compensated_gains_are_stiffer_than_the_rigid_ones_by_the_series_rule() -> None:
    k = stiffness_matrix(1000.0, 1000.0)
    m = map_compensated(G, (0.0, 0.0), k, (0.03, 0.0), SOFT)
    assert m.feasible, m.violations
    k_link = np.diag(m.rigid.joint.kq_nm_per_rad)
    # at (0°, 0°) K_q0 is diagonal: Kp = k / (1 - c k) per joint
    c = SOFT.compliance_rad_per_nm
    assert m.kp_nm_per_rad == pytest.approx(k_link / (1.0 - c * k_link), rel=1e-9)
    assert np.all(m.kp_nm_per_rad > k_link)


def test_stiffness_beyond_the_motor_or_the_transmission_is_infeasible_with_a_reason() -> None:
    k_high = stiffness_matrix(4500.0, 4500.0)  # joint 1 needs 340 N m/rad at the link
    m = map_compensated(G, (0.0, 0.0), k_high, (0.03, 0.0), SOFT, path_s_m=np.zeros(1))
    assert not m.feasible
    kp_limit = [v for v in m.violations if v.limit is LimitKind.JOINT_STIFFNESS_MAX]
    assert kp_limit
    assert kp_limit[0].joint == 1
    assert "through its transmission" in kp_limit[0].message
    assert "above the limit 500.0 N·m/rad" in kp_limit[0].message
    soft = Transmission((JointTransmission(1.0 / 300.0), JointTransmission(1.0 / 300.0)))
    m = map_compensated(G, (0.0, 0.0), k_high, (0.03, 0.0), soft, path_s_m=np.zeros(1))
    reasons = [v.message for v in m.violations if v.limit is LimitKind.JOINT_STIFFNESS_MAX]
    assert any("at or above the stiffness of its own transmission" in r for r in reasons)
    assert np.isnan(m.kp_nm_per_rad).all()


def test_friction_is_fed_forward_only_while_the_motor_turns() -> None:
    assert friction_feedforward_nm(SOFT, (0.0, 0.0)) == pytest.approx([0.0, 0.0], abs=0.0)
    fast = friction_feedforward_nm(SOFT, (1.0, -1.0))
    assert fast == pytest.approx([0.55, -0.55], rel=1e-6)


def test_bad_transmissions_are_refused() -> None:
    with pytest.raises(ValueError, match="compliance"):
        JointTransmission(-1e-3)
    with pytest.raises(ValueError, match="backlash"):
        JointTransmission(1e-3, backlash_rad=math.nan)


def test_the_per_cycle_law_equals_the_vectorised_functions() -> None:
    k = np.array([[2500.0, 400.0], [400.0, 1200.0]])
    kp = np.array([210.0, 160.0])
    law = CompensatedLaw(G, k, Q30, kp, SOFT)
    rng = np.random.default_rng(7)
    c = SOFT.compliance_rad_per_nm
    for _ in range(20):
        q_m = Q30 + rng.uniform(-0.1, 0.1, size=2)
        qd_m = rng.uniform(-0.5, 0.5, size=2)
        expected = compensated_feedforward_nm(G, k, Q30, kp, c, q_m) + friction_feedforward_nm(
            SOFT, qd_m
        )
        got = law((float(q_m[0]), float(q_m[1])), (float(qd_m[0]), float(qd_m[1])))
        assert got == pytest.approx(expected, abs=1e-9)
