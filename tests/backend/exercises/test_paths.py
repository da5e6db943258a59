"""Paths, minimum-jerk motion, exercise plans and their workspace check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.exercises import (
    ExerciseError,
    ExerciseKind,
    centre_out,
    centre_out_targets_m,
    circle_path,
    figure_eight_path,
    free_exploration,
    line_path,
    minimum_jerk_fraction,
    minimum_jerk_trajectory_m,
    polyline_path,
    trace,
)
from backend.exercises.minimum_jerk import PEAK_ACCEL_FACTOR, PEAK_SPEED_FACTOR

CENTRE = (0.0, 0.4)


def everywhere(x_m: float, y_m: float) -> bool:
    return True


def test_line_and_circle_lengths() -> None:
    assert line_path((0, 0), (0.3, 0.4)).length_m == pytest.approx(0.5)
    circle = circle_path(CENTRE, 0.1)
    assert circle.length_m == pytest.approx(2 * math.pi * 0.1, rel=1e-4)
    assert circle.start_m == pytest.approx(circle.end_m)
    assert circle.point_at(circle.length_m / 4) == pytest.approx((0.0, 0.5), abs=1e-4)


def test_figure_eight_starts_at_the_centre_and_crosses_there() -> None:
    eight = figure_eight_path(CENTRE, 0.1)
    assert eight.start_m == pytest.approx(CENTRE)
    assert eight.end_m == pytest.approx(CENTRE)
    assert eight.point_at(eight.length_m / 2) == pytest.approx(CENTRE, abs=1e-4)
    xs, ys = eight.points_m[:, 0], eight.points_m[:, 1]
    assert np.ptp(xs) == pytest.approx(0.2, rel=1e-3)
    assert np.ptp(ys) == pytest.approx(0.1, rel=1e-3)


def test_point_at_clamps_and_interpolates() -> None:
    path = polyline_path([(0, 0), (1, 0), (1, 1)])
    assert path.point_at(-1.0) == (0.0, 0.0)
    assert path.point_at(5.0) == (1.0, 1.0)
    assert path.point_at(1.5) == pytest.approx((1.0, 0.5))
    np.testing.assert_allclose(path.points_at([0.5, 1.5]), [[0.5, 0.0], [1.0, 0.5]])


def test_nearest_with_and_without_window() -> None:
    path = polyline_path([(0, 0), (1, 0), (1, 1)])
    assert path.nearest(0.4, 0.3) == pytest.approx((0.4, 0.3))
    assert path.nearest(1.3, 0.6) == pytest.approx((1.6, 0.3))
    s, _ = path.nearest(1.3, 0.6, s_lo_m=0.0, s_hi_m=0.9)  # window keeps it on the first leg
    assert s == pytest.approx(0.9)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-0.3, 0.3), y=st.floats(0.1, 0.7))
def test_nearest_is_no_farther_than_any_vertex(x: float, y: float) -> None:
    path = circle_path(CENTRE, 0.1)
    s, d = path.nearest(x, y)
    assert math.dist(path.point_at(s), (x, y)) == pytest.approx(d, abs=1e-9)
    assert d <= float(np.min(np.hypot(*(path.points_m - (x, y)).T))) + 1e-12
    assert d == pytest.approx(abs(math.dist((x, y), CENTRE) - 0.1), abs=1e-4)


def test_minimum_jerk_profile() -> None:
    assert minimum_jerk_fraction(-1.0) == 0.0
    assert minimum_jerk_fraction(2.0) == 1.0
    assert minimum_jerk_fraction(0.5) == pytest.approx(0.5)
    t = np.linspace(0.0, 2.0, 20001)
    p = minimum_jerk_trajectory_m((0, 0), (0.1, 0), 2.0, t)
    v = np.gradient(p[:, 0], t)
    a = np.gradient(v, t)
    assert v.max() == pytest.approx(PEAK_SPEED_FACTOR * 0.1 / 2.0, rel=1e-4)
    assert a.max() == pytest.approx(PEAK_ACCEL_FACTOR * 0.1 / 4.0, rel=1e-3)
    assert p[0] == pytest.approx((0, 0))
    assert p[-1] == pytest.approx((0.1, 0))


def test_centre_out_targets_and_timing() -> None:
    targets = centre_out_targets_m(CENTRE, n_targets=4, distance_m=0.1)
    np.testing.assert_allclose(targets, [[0.1, 0.4], [0, 0.5], [-0.1, 0.4], [0, 0.3]], atol=1e-12)
    ex = centre_out(CENTRE, workspace_ok=everywhere, n_targets=4, movement_time_s=1.5,
                    hold_s=0.5, rest_s=1.0, lead_in_s=2.0)  # fmt: skip
    assert ex.kind is ExerciseKind.REACH
    assert len(ex.legs) == 8
    assert ex.t_total_s == pytest.approx(2.0 + 4 * (1.5 + 0.5 + 1.5 + 1.0))
    assert ex.legs[0].p_target_m == pytest.approx(tuple(targets[0]))
    assert ex.legs[1].p_target_m == pytest.approx(CENTRE)
    # The reference trajectory between targets is minimum-jerk.
    tau = 2.0 + np.linspace(0.0, 1.5, 7)
    expected = minimum_jerk_trajectory_m(CENTRE, targets[0], 1.5, tau - 2.0)
    np.testing.assert_allclose(ex.reference_trajectory_m(tau), expected, atol=1e-12)
    assert ex.nominal_m(0.5) == pytest.approx(CENTRE)  # lead-in: at the start


def test_targets_outside_the_workspace_are_refused() -> None:
    def inside_disc(x_m: float, y_m: float) -> bool:
        return math.dist((x_m, y_m), CENTRE) <= 0.12

    centre_out(CENTRE, workspace_ok=inside_disc, distance_m=0.1)
    with pytest.raises(ExerciseError, match="outside the workspace"):
        centre_out(CENTRE, workspace_ok=inside_disc, distance_m=0.15)
    with pytest.raises(ExerciseError):
        trace(circle_path(CENTRE, 0.13), workspace_ok=inside_disc)
    trace(figure_eight_path(CENTRE, 0.1), workspace_ok=inside_disc)


def test_trace_laps_and_bad_arguments() -> None:
    line = line_path((0.0, 0.4), (0.1, 0.4))
    ex = trace(line, workspace_ok=everywhere, speed_m_per_s=0.05, laps=3, lead_in_s=1.0)
    assert [leg.p_target_m for leg in ex.legs] == [(0.1, 0.4), (0.0, 0.4), (0.1, 0.4)]
    assert ex.t_total_s == pytest.approx(1.0 + 3 * 2.0)
    for bad in ({"speed_m_per_s": 0.0}, {"laps": 0}, {"pause_s": -1.0}):
        with pytest.raises(ExerciseError):
            trace(line, workspace_ok=everywhere, **bad)
    with pytest.raises(ExerciseError):
        free_exploration(duration_s=math.nan)
    with pytest.raises(ValueError, match="must be distinct"):
        polyline_path([(0, 0), (0, 0)])
