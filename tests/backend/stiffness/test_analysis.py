"""Targets, ellipses, achieved stiffness, reachability, force profile, feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from backend.stiffness import (
    AK70_10,
    ClinicCaps,
    LimitKind,
    Method,
    MotorLimits,
    StiffnessTargetError,
    achieved_stiffness,
    ellipse_of,
    map_stiffness,
    reachability_residual,
    stiffness_from_ellipse,
    stiffness_matrix,
    worst_directional_error,
)
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import OutsideWorkspaceError, SingularPoseError, jacobian


@given(st.floats(10, 5000), st.floats(0.05, 1.0), st.floats(-1.5, 1.5))
def test_ellipse_round_trip(k_major: float, ratio: float, angle: float) -> None:
    k = stiffness_from_ellipse(k_major, ratio * k_major, angle)
    e = ellipse_of(k)
    assert e.k_major_n_per_m == pytest.approx(k_major, rel=1e-9)
    assert e.k_minor_n_per_m == pytest.approx(ratio * k_major, rel=1e-9)
    if ratio < 0.99:  # the angle of a circle is undefined
        diff = (e.angle_rad - angle + math.pi / 2) % math.pi - math.pi / 2
        assert abs(diff) < 1e-6


@pytest.mark.parametrize(
    ("kx", "ky", "kxy", "match"),
    [
        (math.nan, 1.0, 0.0, "finite"),
        (1.0, math.inf, 0.0, "finite"),
        (-1.0, 1.0, 0.0, "positive"),
        (0.0, 1.0, 0.0, "positive"),
        (100.0, 100.0, 100.0, "not positive definite"),
    ],
)
def test_bad_targets_are_refused(kx: float, ky: float, kxy: float, match: str) -> None:
    with pytest.raises(StiffnessTargetError, match=match):
        stiffness_matrix(kx, ky, kxy)


@given(
    st.floats(100, 3000),
    st.floats(100, 3000),
    st.floats(-0.9, 0.9),
    st.floats(0.2, 3.0),
    st.floats(0.2, 3.0),
)
def test_worst_directional_error_is_the_max_over_sampled_directions(
    kx: float, ky: float, rho: float, s1: float, s2: float
) -> None:
    k = stiffness_matrix(kx, ky, rho * math.sqrt(kx * ky))
    k_ach = np.diag([s1, s2]) @ k @ np.diag([s1, s2])
    phi = np.linspace(0, math.pi, 20001)
    u = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    ratio = np.einsum("ni,ij,nj->n", u, k_ach, u) / np.einsum("ni,ij,nj->n", u, k, u)
    sampled = float(np.max(np.abs(ratio - 1)))
    exact = worst_directional_error(k, k_ach)
    assert exact >= sampled - 1e-9
    assert exact == pytest.approx(sampled, rel=1e-4, abs=1e-9)


def test_achieved_stiffness_inverts_the_joint_mapping() -> None:
    q0 = np.radians([20.0, 40.0])
    kt = np.array([120.0, 80.0])
    k_ach = achieved_stiffness(G, q0, kt)
    j = jacobian(G, q0)
    np.testing.assert_allclose(j.T @ k_ach @ j, np.diag(kt), atol=1e-9)


def test_reachability_residual_is_zero_iff_links_are_perpendicular_for_isotropic_k() -> None:
    k = np.diag([1000.0, 1000.0])
    assert reachability_residual(G, np.radians([30.0, 30.0]), k) < 1e-12
    assert reachability_residual(G, np.radians([0.0, 0.0]), k) < 1e-12
    assert reachability_residual(G, np.radians([30.0, 0.0]), k) > 0.1
    # the criterion of STIFFNESS.md: k_x sin t1 cos t2 - k_y cos t1 sin t2 - k_xy cos(t1 + t2)
    t1, t2 = np.radians([25.0, 55.0])
    kx, ky = 1500.0, 1500.0 * math.sin(t1) * math.cos(t2) / (math.cos(t1) * math.sin(t2))
    assert reachability_residual(G, np.array([t1, t2]), np.diag([kx, ky])) < 1e-12


def test_hybrid_is_exact_where_paper_is_not() -> None:
    q0 = np.radians([40.0, 20.0])
    k = stiffness_from_ellipse(2000.0, 800.0, math.radians(30))
    hybrid = map_stiffness(G, q0, k, [0.0, 0.03], Method.HYBRID)
    paper = map_stiffness(G, q0, k, [0.0, 0.03], Method.PAPER)
    # the law itself is exact (the worst error of the mathematics, without the protocol) ...
    assert hybrid.worst_error_ideal < 1e-12
    np.testing.assert_allclose(hybrid.k_ideal_n_per_m, k)
    assert paper.worst_error_ideal > 0.05
    assert paper.worst_error > 0.05
    # ... and through the command path it is not: the protocol's quantisation shows, and the
    # hybrid law stays within 1.5x of the quantisation floor at every reported amplitude
    assert hybrid.accuracy is not None
    assert 0.0 < hybrid.worst_error < paper.worst_error
    for a in hybrid.accuracy.amplitudes:
        assert a.floor > 0.0
        assert 0.0 < a.worst_error <= 1.5 * a.floor
        assert a.k_directional_n_per_m.shape == a.k_designated_n_per_m.shape == (48,)
        rel = np.abs(a.k_directional_n_per_m / a.k_designated_n_per_m - 1.0)
        assert np.max(rel) == pytest.approx(a.worst_error)
        u = a.worst_direction
        assert rel[int(np.argmax(rel))] == pytest.approx(a.worst_error)
        assert u @ k @ u == pytest.approx(a.k_designated_n_per_m[int(np.argmax(rel))])
    np.testing.assert_allclose(hybrid.k_achieved_n_per_m, k, rtol=0.05, atol=0.05 * 2000.0)
    # the hybrid profile is the ideal spring on both sides
    assert hybrid.profile.k_plus_n_per_m == pytest.approx(hybrid.profile.k_designated_n_per_m)
    assert hybrid.profile.k_minus_n_per_m == pytest.approx(hybrid.profile.k_designated_n_per_m)


def test_force_profile_path_and_sides() -> None:
    r = map_stiffness(G, np.radians([30.0, 30.0]), np.diag([1500.0] * 2), [0, 0.03], Method.PAPER)
    p = r.profile
    np.testing.assert_allclose(p.s_m, np.arange(-15, 16) * 0.002, atol=1e-15)
    assert p.force_along_n[p.s_m == 0] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(p.force_along_n) > 0)
    # the paper saw a softer -Y side; exact kinematics agree
    assert p.k_minus_n_per_m < p.k_plus_n_per_m
    assert p.asymmetry > 0.1


def _kinds(r: object) -> list[str]:
    return [v.limit.value for v in r.violations]  # type: ignore[attr-defined]


def test_each_violation_names_limit_value_and_bound() -> None:
    q0 = np.radians([30.0, 30.0])
    k = np.diag([1500.0] * 2)
    # Kp over a tighter motor limit
    weak = MotorLimits(kp_max_nm_per_rad=50.0)
    r = map_stiffness(G, q0, k, [0, 0.03], Method.PAPER, motors=(weak, weak))
    v = [x for x in r.violations if x.limit is LimitKind.JOINT_STIFFNESS_MAX]
    assert {x.joint for x in v} == {1, 2}
    assert v[0].bound == 50.0
    assert v[0].value == pytest.approx(r.k_theta_nm_per_rad[0])
    assert "exceeds the limit 50.0 N·m/rad" in v[0].message
    # torque at the predicted displacement over a continuous limit
    cont = MotorLimits(torque_continuous_nm=1.0)
    r = map_stiffness(G, q0, k, [0, 0.03], Method.PAPER, motors=(cont, cont))
    assert LimitKind.TORQUE in {x.limit for x in r.violations}
    # damping over the motor's range
    r = map_stiffness(G, q0, k, [0, 0.03], Method.PAPER, kd_nms_per_rad=[6.0, 0.1])
    (kd,) = [x for x in r.violations if x.limit is LimitKind.DAMPING_MAX]
    assert kd.joint == 1
    assert kd.value == 6.0
    assert kd.bound == AK70_10.kd_max_nms_per_rad
    # clinic caps: stiffness and force
    caps = ClinicCaps(k_max_n_per_m=1000.0, force_max_n=20.0)
    r = map_stiffness(G, q0, k, [0, 0.03], Method.HYBRID, caps=caps)
    assert set(_kinds(r)) == {"endpoint_stiffness", "force"}
    # near the singularity
    wide = ClinicCaps(min_singularity_margin_rad=math.radians(40.0))
    r = map_stiffness(G, np.radians([60.0, 5.0]), k, [-0.01, 0], Method.HYBRID, caps=wide)
    (sing,) = [x for x in r.violations if x.limit is LimitKind.SINGULARITY]
    assert sing.value < math.radians(40.0)
    assert sing.bound == math.radians(40.0)
    # outside the joint limits
    r = map_stiffness(G, np.radians([85.0, 30.0]), k, [-0.03, 0.0], Method.HYBRID)
    assert "joint_limit" in _kinds(r)
    # a joint that hardly moves in the predicted motion
    r = map_stiffness(
        G,
        np.radians([30.0, 30.0]),
        k,
        [0.03, 0.0],
        Method.PAPER,
        caps=ClinicCaps(min_joint_motion_share=0.5),
    )
    assert "joint_motion" in _kinds(r)


def test_feasible_prescription_has_no_violations() -> None:
    r = map_stiffness(G, np.radians([30.0, 30.0]), np.diag([1000.0] * 2), [0, 0.03], Method.PAPER)
    assert r.feasible
    assert r.violations == []


def test_errors_for_unmappable_input() -> None:
    k = np.diag([1000.0] * 2)
    with pytest.raises(SingularPoseError):
        map_stiffness(G, [math.pi / 2, 0.0], k, [0.0, 0.01], Method.PAPER)
    with pytest.raises(OutsideWorkspaceError):
        map_stiffness(G, [0.0, 0.0], k, [0.5, 0.0], Method.PAPER)
    with pytest.raises(ValueError, match="must not be zero"):
        map_stiffness(G, [0.0, 0.0], k, [0.0, 0.0], Method.PAPER)
    with pytest.raises(ValueError, match="finite"):
        map_stiffness(G, [math.nan, 0.0], k, [0.0, 0.01], Method.PAPER)
    with pytest.raises(StiffnessTargetError):
        map_stiffness(G, [0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], [0.0, 0.01], Method.PAPER)
