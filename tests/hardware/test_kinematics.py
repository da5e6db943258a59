"""Arm model: FK/IK round trips, analytic derivatives against finite differences, errors."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hardware.arm.kinematics as kinematics_module
from hardware.arm import (
    DEFAULT_GEOMETRY,
    ArmGeometry,
    JointLimitError,
    OutsideWorkspaceError,
    SingularPoseError,
    check_joint_limits,
    check_not_singular,
    elbow_branch,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_masked,
    jacobian,
    jacobian_determinant,
    second_derivatives,
    singularity_margin_rad,
)

G = DEFAULT_GEOMETRY
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


def test_zero_pose_has_perpendicular_links() -> None:
    np.testing.assert_allclose(forward_kinematics(G, [0.0, 0.0]), [0.275, 0.240])
    # theta2 = +90 deg turns link 2 counter-clockwise from +Y to -X (eq. 1-2 convention).
    np.testing.assert_allclose(forward_kinematics(G, [0.0, math.pi / 2]), [0.035, 0.0], atol=1e-15)


@given(angle, angle)
def test_fk_ik_round_trip_on_the_pose_branch(t1: float, t2: float) -> None:
    q = np.array([t1, t2])
    if singularity_margin_rad(q) < 1e-3:
        return  # both branches coincide at the singularity
    p = forward_kinematics(G, q)
    q_back = inverse_kinematics(G, p, q_near_rad=q)
    np.testing.assert_allclose(q_back, q, atol=1e-9)
    assert elbow_branch(q_back) == elbow_branch(q)


@given(angle, angle, st.sampled_from([1, -1]))
def test_ik_fk_round_trip_on_both_branches(t1: float, t2: float, branch: int) -> None:
    p = forward_kinematics(G, np.array([t1, t2]))
    q = inverse_kinematics(G, p, branch=branch)
    np.testing.assert_allclose(forward_kinematics(G, q), p, atol=1e-12)
    if singularity_margin_rad(q) > 1e-6:
        assert int(elbow_branch(q)) == branch


def test_ik_is_vectorised_and_matches_single_calls() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.0, 1.5, size=(50, 2))
    q = q[singularity_margin_rad(q) > 1e-3]
    p = forward_kinematics(G, q)
    q_vec = inverse_kinematics(G, p, q_near_rad=q)
    for i in range(len(q)):
        np.testing.assert_allclose(inverse_kinematics(G, p[i], q_near_rad=q[i]), q_vec[i])
    np.testing.assert_allclose(q_vec, q, atol=1e-9)


def _fd(f: object, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of f (q (2,) -> (2,) array) with respect to q: shape (2, 2)."""
    assert callable(f)
    cols = []
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        cols.append((f(q + e) - f(q - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@given(angle, angle)
def test_jacobian_matches_finite_differences(t1: float, t2: float) -> None:
    q = np.array([t1, t2])
    numeric = _fd(lambda x: forward_kinematics(G, x), q)
    np.testing.assert_allclose(jacobian(G, q), numeric, atol=1e-8)


@given(angle, angle)
def test_second_derivatives_match_finite_differences(t1: float, t2: float) -> None:
    q = np.array([t1, t2])
    h = second_derivatives(G, q)
    for i in range(2):
        numeric = _fd(lambda x, i=i: jacobian(G, x)[i], q)  # d(J[i, a])/dq_b
        np.testing.assert_allclose(h[i], numeric, atol=1e-7)
    assert h[0, 0, 1] == h[0, 1, 0] == h[1, 0, 1] == h[1, 1, 0] == 0.0


@given(angle, angle)
def test_determinant_and_margin(t1: float, t2: float) -> None:
    q = np.array([t1, t2])
    assert math.isclose(
        float(jacobian_determinant(G, q)), float(np.linalg.det(jacobian(G, q))), abs_tol=1e-12
    )
    margin = float(singularity_margin_rad(q))
    assert 0.0 <= margin <= math.pi / 2 + 1e-12
    assert math.isclose(math.sin(margin), abs(math.cos(t1 - t2)), abs_tol=1e-12)


def test_outside_workspace_is_an_error_not_nan() -> None:
    with pytest.raises(OutsideWorkspaceError, match="outside the reachable annulus"):
        inverse_kinematics(G, [0.6, 0.0])
    with pytest.raises(OutsideWorkspaceError):
        inverse_kinematics(G, [[0.3, 0.1], [0.01, 0.0]])
    q, ok = inverse_kinematics_masked(G, np.array([[0.3, 0.1], [0.6, 0.0]]))
    assert ok.tolist() == [True, False]
    assert np.isnan(q[1]).all()
    assert np.isfinite(q[0]).all()


def test_boundary_of_the_annulus_is_reachable() -> None:
    q = inverse_kinematics(G, [G.r_max_m, 0.0])
    np.testing.assert_allclose(forward_kinematics(G, q), [G.r_max_m, 0.0], atol=1e-9)


def test_bad_arguments_raise_value_errors() -> None:
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        forward_kinematics(G, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        inverse_kinematics(G, [math.nan, 0.1])
    with pytest.raises(ValueError, match="branch"):
        inverse_kinematics(G, [0.3, 0.1], branch=0)
    with pytest.raises(ValueError, match="positive finite length"):
        ArmGeometry(l1_m=-0.1)
    with pytest.raises(ValueError, match="min < max"):
        ArmGeometry(q_min_rad=(1.0, 0.0), q_max_rad=(0.0, 1.0))


def test_joint_limit_and_singularity_checks() -> None:
    check_joint_limits(G, np.radians([30.0, 30.0]))
    with pytest.raises(JointLimitError, match="theta1 in"):
        check_joint_limits(G, np.radians([100.0, 0.0]))
    check_not_singular(np.radians([30.0, 30.0]), min_margin_rad=math.radians(10))
    with pytest.raises(SingularPoseError, match="from the singularity"):
        check_not_singular(np.radians([50.0, -35.0]), min_margin_rad=math.radians(10))


@settings(max_examples=30)
@given(st.integers(min_value=1, max_value=4), st.integers(min_value=1, max_value=5))
def test_functions_keep_leading_shapes(a: int, b: int) -> None:
    q = np.random.default_rng(a * 10 + b).uniform(-1, 1, size=(a, b, 2))
    assert forward_kinematics(G, q).shape == (a, b, 2)
    assert jacobian(G, q).shape == (a, b, 2, 2)
    assert second_derivatives(G, q).shape == (a, b, 2, 2, 2)
    assert singularity_margin_rad(q).shape == (a, b)


def test_doctests() -> None:
    result = doctest.testmod(kinematics_module)
    assert result.attempted > 0
    assert result.failed == 0
