"""The three mapping methods, each checked against an independent computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from backend.stiffness import (
    Method,
    hybrid_feedforward_nm,
    joint_stiffness,
    map_stiffness,
    stiffness_from_ellipse,
    stiffness_matrix,
    target_torque_nm,
)
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import forward_kinematics, inverse_kinematics, singularity_margin_rad

PAPER_POSES_DEG = [(0.0, 0.0), (30.0, 30.0)]
TABLE_I_K = [500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0]
AXES = {"x": np.array([0.03, 0.0]), "y": np.array([0.0, 0.03])}


def _sympy_paper(q0_deg: tuple[float, float], kx: float, ky: float, d: np.ndarray) -> np.ndarray:
    """Equations (8)-(12) differentiated symbolically, with IK solved numerically by sympy."""
    t1, t2 = sp.symbols("t1 t2", real=True)
    l1, l2 = sp.Rational(275, 1000), sp.Rational(240, 1000)
    x = l1 * sp.cos(t1) - l2 * sp.sin(t2)
    y = l1 * sp.sin(t1) + l2 * sp.cos(t2)
    xb, yb = sp.symbols("xb yb", real=True)  # the spring deformation, held at d
    tau = sp.Matrix(
        [
            kx * xb * sp.diff(x, t1) + ky * yb * sp.diff(y, t1),
            kx * xb * sp.diff(x, t2) + ky * yb * sp.diff(y, t2),
        ]
    )
    # (9): d tau / d theta, with d xb / d theta = dx/dtheta (chain rule through (6)).
    kq = sp.zeros(2, 2)
    for a, ta in enumerate((t1, t2)):
        for i in range(2):
            kq[i, a] = (
                sp.diff(tau[i], ta)
                + sp.diff(tau[i], xb) * sp.diff(x, ta)
                + sp.diff(tau[i], yb) * sp.diff(y, ta)
            )
    q0 = [math.radians(v) for v in q0_deg]
    subs = {t1: q0[0], t2: q0[1], xb: d[0], yb: d[1]}
    kq_num = np.array(kq.subs(subs).evalf(), dtype=float)
    x0, y0 = float(x.subs(subs)), float(y.subs(subs))
    sol = sp.nsolve([x - (x0 + d[0]), y - (y0 + d[1])], [t1, t2], q0, tol=1e-30, prec=40)
    dq = np.array([float(sol[0]) - q0[0], float(sol[1]) - q0[1]])
    k1 = kq_num[0, 0] + dq[1] / dq[0] * kq_num[0, 1]
    k2 = kq_num[1, 1] + dq[0] / dq[1] * kq_num[1, 0]
    return np.array([k1, k2])


@pytest.mark.parametrize("q0_deg", [*PAPER_POSES_DEG, (45.0, 10.0), (-10.0, 60.0)])
@pytest.mark.parametrize("axis", ["x", "y"])
def test_paper_reproduces_the_closed_form_symbolically(
    q0_deg: tuple[float, float], axis: str
) -> None:
    kx, ky = 1500.0, 900.0
    d = AXES[axis]
    ours = joint_stiffness(G, np.radians(q0_deg), np.diag([kx, ky]), d, Method.PAPER)
    np.testing.assert_allclose(ours.k_theta_nm_per_rad, _sympy_paper(q0_deg, kx, ky, d), rtol=1e-9)


Case = tuple[np.ndarray, np.ndarray, np.ndarray]


@st.composite
def cases(draw: st.DrawFn) -> Case:
    """A reference pose away from the singular band, an SPD target (any k_xy) and a 30 mm
    predicted displacement in any direction: (q0_rad, k_n_per_m, d_m)."""
    q0 = np.array([draw(st.floats(-0.4, 1.4)), draw(st.floats(-0.4, 1.4))])
    assume(singularity_margin_rad(q0) >= 0.2)
    kx, ky = draw(st.floats(200, 4000)), draw(st.floats(200, 4000))
    k = stiffness_matrix(kx, ky, draw(st.floats(-0.9, 0.9)) * math.sqrt(kx * ky))
    phi = draw(st.floats(0, 2 * math.pi))
    return q0, k, 0.03 * np.array([math.cos(phi), math.sin(phi)])


@settings(max_examples=60, deadline=None)
@given(cases())
def test_paper_kq_equals_finite_differences_of_the_torque(case: Case) -> None:
    """K_q of eq. (9) is the derivative of tau(q) = J(q)^T K (p(q) - p0 + d) at q0."""
    q0, k, d = case
    p0 = forward_kinematics(G, q0)

    def tau(q: np.ndarray) -> np.ndarray:
        from hardware.arm import jacobian

        return jacobian(G, q).T @ k @ (forward_kinematics(G, q) - p0 + d)

    h = 1e-6
    numeric = np.stack([(tau(q0 + h * e) - tau(q0 - h * e)) / (2 * h) for e in np.eye(2)], axis=-1)
    res = joint_stiffness(G, q0, k, d, Method.PAPER)
    np.testing.assert_allclose(res.kq_nm_per_rad, numeric, rtol=1e-6, atol=1e-6)


def _numeric_holding_force(q: np.ndarray, tau_nm: np.ndarray) -> np.ndarray:
    """F with J^T F = -tau, using a finite-difference Jacobian (independent of the mapper)."""
    h = 1e-7
    j = np.stack(
        [
            (forward_kinematics(G, q + h * e) - forward_kinematics(G, q - h * e)) / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    return np.linalg.solve(j.T, -tau_nm)


@settings(max_examples=80, deadline=None)
@given(cases())
def test_secant_force_at_the_predicted_point_is_k_d(case: Case) -> None:
    q0, k, d = case
    try:
        q1 = inverse_kinematics(G, forward_kinematics(G, q0) + d, q_near_rad=q0)
    except ValueError:
        return
    res = joint_stiffness(G, q0, k, d, Method.SECANT)
    if np.min(res.joint_motion_share) < 1e-3:
        return  # ill-conditioned: reported as a violation instead (see test_feasibility)
    tau = -res.k_theta_nm_per_rad * (q1 - q0)  # the motors' spring torque at q1
    force = _numeric_holding_force(q1, tau)
    kd = k @ d
    assert np.linalg.norm(force - kd) <= 1e-7 * np.linalg.norm(kd)
    # the same with exact derivatives: 1e-9 relative
    from backend.stiffness.analysis import holding_force_n

    exact = holding_force_n(G, q1, tau)
    assert np.linalg.norm(exact - kd) <= 1e-9 * np.linalg.norm(kd)


def _directional_stiffness_sim(
    q0: np.ndarray, k: np.ndarray, kp: np.ndarray, u: np.ndarray, delta_m: float = 1e-4
) -> float:
    """Quasi-static: push the endpoint delta along u, read the holding force from the motors'
    total torque Kp (q0 - q) + tau_ff(q), return the stiffness along u."""
    q = inverse_kinematics(G, forward_kinematics(G, q0) + delta_m * u, q_near_rad=q0)
    tau = kp * (q0 - q) + hybrid_feedforward_nm(G, k, q0, kp, q)
    return float(u @ _numeric_holding_force(q, tau)) / delta_m


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.5, 1.5),
    st.floats(-0.5, 1.5),
    st.floats(200, 4000),
    st.floats(0.1, 1.0),
    st.floats(-math.pi, math.pi),
)
def test_hybrid_renders_k_in_every_direction(
    t1: float, t2: float, k_major: float, ratio: float, angle_rad: float
) -> None:
    q0 = np.array([t1, t2])
    if singularity_margin_rad(q0) < math.radians(10):
        return
    k = stiffness_from_ellipse(k_major, ratio * k_major, angle_rad)
    res = joint_stiffness(G, q0, k, np.array([0.03, 0.0]), Method.HYBRID)
    for phi in np.linspace(0, 2 * math.pi, 16, endpoint=False):
        u = np.array([math.cos(phi), math.sin(phi)])
        rendered = _directional_stiffness_sim(q0, k, res.k_theta_nm_per_rad, u)
        assert rendered == pytest.approx(float(u @ k @ u), rel=5e-3)


def test_hybrid_gains_are_the_diagonal_of_jt_k_j() -> None:
    q0 = np.radians([20.0, 50.0])
    k = stiffness_matrix(1200.0, 800.0, 100.0)
    from hardware.arm import jacobian

    j = jacobian(G, q0)
    res = joint_stiffness(G, q0, k, np.array([0.0, 0.03]), Method.HYBRID)
    np.testing.assert_allclose(res.k_theta_nm_per_rad, np.diag(j.T @ k @ j))
    # at the reference point the feed-forward is zero
    np.testing.assert_allclose(hybrid_feedforward_nm(G, k, q0, res.k_theta_nm_per_rad, q0), 0.0)
    np.testing.assert_allclose(target_torque_nm(G, k, q0, q0), 0.0)


@pytest.mark.parametrize("q0_deg", PAPER_POSES_DEG)
@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("k_n_per_m", TABLE_I_K)
def test_paper_poses_give_positive_paper_gains_and_report_asymmetry(
    q0_deg: tuple[float, float], axis: str, k_n_per_m: float
) -> None:
    r = map_stiffness(G, np.radians(q0_deg), np.diag([k_n_per_m] * 2), AXES[axis], Method.PAPER)
    assert np.all(r.k_theta_nm_per_rad > 0)
    assert r.feasible, r.violations
    # the + side is close to the designated stiffness; the asymmetry is reported, not hidden
    assert r.profile.k_plus_n_per_m == pytest.approx(k_n_per_m, rel=0.05)
    assert math.isfinite(r.profile.asymmetry)
    assert r.profile.k_minus_n_per_m != pytest.approx(r.profile.k_plus_n_per_m, rel=1e-4)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_secant_at_the_paper_poses(axis: str) -> None:
    """At (30, 30) deg secant is positive and exact at +d; at (0, 0) deg one joint hardly moves
    in the predicted motion (under 7 %) and the exact secant needs a slightly negative stiffness
    there: that is reported as a violation, never clamped."""
    r30 = map_stiffness(G, np.radians([30, 30]), np.diag([1500.0] * 2), AXES[axis], Method.SECANT)
    assert np.all(r30.k_theta_nm_per_rad > 0)
    assert r30.feasible
    r0 = map_stiffness(G, np.radians([0, 0]), np.diag([1500.0] * 2), AXES[axis], Method.SECANT)
    still = 0 if axis == "x" else 1
    assert r0.joint.joint_motion_share[still] < 0.07
    assert r0.k_theta_nm_per_rad[still] < 0
    assert [v.limit.value for v in r0.violations] == ["joint_stiffness_negative"]
    assert r0.violations[0].joint == still + 1


def test_vectorised_methods_equal_single_pose_calls() -> None:
    rng = np.random.default_rng(3)
    q0 = rng.uniform(-0.3, 1.3, size=(40, 2))
    q0 = q0[singularity_margin_rad(q0) > 0.3]
    k = stiffness_matrix(1300.0, 700.0, 200.0)
    d = np.array([0.01, 0.02])
    for method in Method:
        vec = joint_stiffness(G, q0, k, d, method)
        for i in range(len(q0)):
            one = joint_stiffness(G, q0[i], k, d, method)
            np.testing.assert_allclose(vec.k_theta_nm_per_rad[i], one.k_theta_nm_per_rad)
            np.testing.assert_allclose(vec.kq_nm_per_rad[i], one.kq_nm_per_rad)
