"""Workspace area (convex hull), session aggregates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.outcomes import (
    CM2_PER_M2,
    EndpointTrajectory,
    Measure,
    Trial,
    aggregate,
    area_m2_to_cm2,
    convex_hull_m,
    distance_to_polyline_m,
    session_measures,
    workspace_area_m2,
)
from tests.backend.outcomes._trajectories import reach

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def test_unit_square_hull_area_is_one_square_metre() -> None:
    inside = np.random.default_rng(0).uniform(0.0, 1.0, (50, 2))
    assert workspace_area_m2(np.concatenate([UNIT_SQUARE, inside])) == pytest.approx(1.0)
    assert area_m2_to_cm2(1.0) == CM2_PER_M2 == 1.0e4


def test_degenerate_hulls_have_zero_area() -> None:
    assert workspace_area_m2(np.zeros((5, 2))) == 0.0
    assert workspace_area_m2(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])) == 0.0
    assert workspace_area_m2(np.array([[0.0, 0.0], [1.0, 0.0]])) == 0.0


def test_triangle_and_circle_areas() -> None:
    assert workspace_area_m2(np.array([[0, 0], [0.2, 0], [0, 0.1]])) == pytest.approx(0.01)
    th = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    circle = 0.1 * np.stack([np.cos(th), np.sin(th)], axis=1)
    assert workspace_area_m2(circle) == pytest.approx(math.pi * 0.01, rel=1e-5)


def test_hull_is_counter_clockwise_without_collinear_points() -> None:
    pts = np.concatenate([UNIT_SQUARE, [[0.5, 0.0], [0.5, 0.5]]])
    hull = convex_hull_m(pts)
    assert hull.shape == (4, 2)
    x, y = hull[:, 0], hull[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0.0


def test_distance_to_polyline() -> None:
    poly = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    d = distance_to_polyline_m(np.array([[0.5, 0.2], [2.0, 0.5], [-1.0, 0.0]]), poly)
    np.testing.assert_allclose(d, [0.2, 1.0, 1.0])


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    theta_rad=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    scale=st.floats(0.1, 10.0),
)
def test_hull_area_invariance_and_scaling(
    seed: int, theta_rad: float, shift: tuple[float, float], scale: float
) -> None:
    p = np.random.default_rng(seed).normal(size=(30, 2))
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    moved = scale * p @ np.array([[c, -s], [s, c]]).T + np.array(shift)
    assert workspace_area_m2(moved) == pytest.approx(scale**2 * workspace_area_m2(p), rel=1e-9)
    hull = convex_hull_m(p)
    # Every point is inside (or on) the hull: left of or on every counter-clockwise edge.
    edges = np.roll(hull, -1, axis=0) - hull
    rel = p[:, None, :] - hull[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    assert np.all(cross >= -1e-12)


def test_aggregate_skips_missing_and_non_finite() -> None:
    agg = aggregate([1.0, None, 3.0, math.inf, math.nan])
    assert agg is not None
    assert (agg.mean, agg.median, agg.n) == (2.0, 2.0, 2)
    assert agg.sd == pytest.approx(math.sqrt(2.0))
    assert aggregate([None, math.nan]) is None


def test_session_of_two_reaches() -> None:
    t1, p1 = reach(np.zeros(2), np.array([0.1, 0.0]), t_start_s=0.5, duration_s=1.0, t_total_s=2.0)
    _, p2 = reach(np.array([0.1, 0.0]), np.array([0.1, 0.1]), t_start_s=0.5, duration_s=1.5,
                  t_total_s=2.5)  # fmt: skip
    t_s = np.concatenate([t1, 2.0 + np.arange(p2.shape[0]) / 100.0])
    p_m = np.concatenate([p1, p2])
    assisted = t_s >= 2.0
    traj = EndpointTrajectory.from_arrays(t_s, p_m, assisted=assisted)
    trials = [Trial(0.2, np.array([0.1, 0.0])), Trial(2.2, np.array([0.1, 0.1]))]
    session = session_measures(traj, trials)
    assert len(session.movements) == 2
    values = session.values()
    assert values[Measure.N_MOVEMENTS] == 2.0
    assert values[Measure.WORKSPACE_AREA] == pytest.approx(0.005, rel=1e-3)  # half of 10x10 cm
    assert values[Measure.ASSISTED_SHARE] == pytest.approx(2.5 / t_s[-1], rel=0.01)
    mt = session.aggregate(Measure.MOVEMENT_TIME)
    assert mt is not None
    assert mt.n == 2
    assert values[Measure.MOVEMENT_TIME] == pytest.approx(mt.mean)
    assert Measure.MEAN_FORCE not in values  # no force recorded
    with pytest.raises(ValueError, match="session-level measure"):
        session.aggregate(Measure.WORKSPACE_AREA)
    untargeted = session_measures(traj)
    assert len(untargeted.movements) == 2
    assert untargeted.movements[0].endpoint_error_m is None
