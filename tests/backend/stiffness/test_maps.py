"""Workspace maps: vectorised equals per-pose, and the paper's observations show."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.stiffness import (
    Axis,
    Method,
    WorkspaceMap,
    grid_over_limits,
    joint_stiffness,
    workspace_map,
)
from hardware.arm import DEFAULT_GEOMETRY as G


def _map(method: Method, axis: Axis, step_deg: float = 2.0) -> WorkspaceMap:
    t1, t2 = grid_over_limits(G, math.radians(step_deg))
    return workspace_map(
        G, method, kx_n_per_m=1000.0, ky_n_per_m=1000.0, axis=axis, theta1_rad=t1, theta2_rad=t2
    )


def test_grid_covers_the_joint_limits() -> None:
    t1, t2 = grid_over_limits(G, math.radians(1.0))
    assert t1[0] == G.q_min_rad[0]
    assert t1[-1] == pytest.approx(G.q_max_rad[0])
    assert t1.size == 121
    assert t2.size == 121
    with pytest.raises(ValueError, match="grid step must be a positive"):
        grid_over_limits(G, 0.0)


@pytest.mark.parametrize("method", list(Method))
def test_map_equals_per_pose_computation(method: Method) -> None:
    m = _map(method, Axis.Y, step_deg=10.0)
    k = np.diag([1000.0, 1000.0])
    for i, t1 in enumerate(m.theta1_rad):
        for j, t2 in enumerate(m.theta2_rad):
            if m.singular[i, j] or m.unreachable[i, j]:
                assert np.isnan(m.k_theta_nm_per_rad[i, j]).all()
                continue
            one = joint_stiffness(G, np.array([t1, t2]), k, np.array([0.0, 0.03]), method)
            np.testing.assert_allclose(
                m.k_theta_nm_per_rad[i, j],
                one.k_theta_nm_per_rad,
                rtol=1e-12,
            )


def test_paper_observations_are_visible() -> None:
    """Fig. 2: k_t1/k_x grows with theta1 at a fixed theta2 and blows up near theta2 = 0 where
    the predicted X motion leaves joint 1 still."""
    m = _map(Method.PAPER, Axis.X, step_deg=1.0)
    t1 = np.degrees(m.theta1_rad)
    t2 = np.degrees(m.theta2_rad)
    ratio = m.ratio_per_m2[..., 0]
    j40 = int(np.argmin(np.abs(t2 - 40.0)))
    rows = (t1 >= 10) & (t1 <= 60)
    column = ratio[rows, j40]
    assert np.all(np.isfinite(column))
    assert np.all(np.diff(column) > 0)
    i30 = int(np.argmin(np.abs(t1 - 30.0)))
    near_zero = np.abs(ratio[i30, (t2 > -5) & (t2 < 10)])
    typical = np.abs(ratio[i30, (t2 > 30) & (t2 < 60)])
    assert np.nanmax(near_zero) > 10 * np.nanmax(typical)


def test_singular_band_and_masks() -> None:
    m = _map(Method.HYBRID, Axis.X, step_deg=1.0)
    q1, q2 = np.meshgrid(m.theta1_rad, m.theta2_rad, indexing="ij")
    margin = np.arcsin(np.abs(np.cos(q1 - q2)))
    np.testing.assert_array_equal(m.singular, margin < math.radians(10.0))
    assert m.infeasible[m.singular].all()
    assert np.nanmax(m.worst_error_ideal) == 0.0
    paper = _map(Method.PAPER, Axis.X, step_deg=1.0)
    assert np.nanmax(paper.worst_error_ideal) > 0.5
    # through the command path the hybrid law is not exact (the protocol's quantisation), and
    # far better than the paper's gains, wherever the prescription is feasible
    hybrid_ok = m.worst_error[~m.infeasible]
    paper_ok = paper.worst_error[~paper.infeasible]
    assert hybrid_ok.size > 1000
    assert paper_ok.size > 1000
    assert np.min(hybrid_ok) > 0.0
    assert np.max(hybrid_ok) < 0.05 < np.max(paper_ok)
