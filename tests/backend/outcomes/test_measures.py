"""Per-movement measures and segmentation: hand-made vectors and invariance properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.outcomes import (
    MEASURES_V1,
    SEGMENTATION_V1,
    EndpointTrajectory,
    MeasureParams,
    Movement,
    SegmentationParams,
    Trial,
    count_speed_peaks,
    movement_measures,
    segment_movements,
    trial_measures,
)
from tests.backend.outcomes._trajectories import FS_HZ, minimum_jerk_s, reach

ORIGIN = np.zeros(2)
TARGET = np.array([0.10, 0.0])


def _whole(traj: EndpointTrajectory) -> Movement:
    return Movement(0, traj.n - 1, float(traj.t_s[0]), float(traj.t_s[-1]))


def _straight_line(speed_m_per_s: float = 0.1, n: int = 101) -> EndpointTrajectory:
    t_s = np.arange(n) / FS_HZ
    p_m = np.stack([speed_m_per_s * t_s, np.zeros(n)], axis=1)
    return EndpointTrajectory.from_arrays(t_s, p_m)


def test_straight_constant_speed_line() -> None:
    traj = _straight_line(0.1)
    m = movement_measures(traj, _whole(traj), trial=Trial(0.0, np.array([0.1, 0.0])))
    assert m.path_length_ratio == pytest.approx(1.0)
    assert m.n_speed_peaks == 1
    assert m.movement_time_s == pytest.approx(1.0)
    assert m.peak_speed_m_per_s == pytest.approx(0.1)
    assert m.mean_speed_m_per_s == pytest.approx(0.1)
    assert m.path_length_m == pytest.approx(0.1)
    assert m.endpoint_error_m == pytest.approx(0.0, abs=1e-12)
    assert m.initial_direction_error_rad == pytest.approx(0.0, abs=1e-12)
    assert m.mean_path_deviation_m == pytest.approx(0.0, abs=1e-12)
    assert m.reaction_time_s == pytest.approx(0.0)
    assert m.ldlj > 20.0  # jerk-free up to rounding (exactly jerk-free gives +inf)
    assert m.mean_force_n is None
    assert m.assisted_share is None


def test_two_bump_speed_profile_has_two_peaks() -> None:
    t_s = np.arange(-1.0, 1.0, 0.01)
    speed = np.exp(-40.0 * (t_s - 0.4) ** 2) + np.exp(-40.0 * (t_s + 0.4) ** 2)
    assert count_speed_peaks(speed, prominence_m_per_s=0.01) == 2
    assert count_speed_peaks(np.exp(-5.0 * t_s**2), prominence_m_per_s=0.01) == 1
    # Ripple below the prominence is not a peak.
    ripple = np.exp(-5.0 * t_s**2) + 0.002 * np.sin(40.0 * t_s)
    assert count_speed_peaks(ripple, prominence_m_per_s=0.01) == 1


def test_two_submovements_along_a_line_give_two_peaks() -> None:
    t_s = np.arange(200) / FS_HZ
    s = 0.05 * minimum_jerk_s(t_s / 1.0) + 0.05 * minimum_jerk_s((t_s - 1.0) / 1.0)
    traj = EndpointTrajectory.from_arrays(t_s, np.stack([s, 0 * s], axis=1))
    m = movement_measures(traj, _whole(traj))
    assert m.n_speed_peaks == 2
    assert m.path_length_ratio == pytest.approx(1.0)


def test_l_shaped_path_length_ratio_is_sqrt2() -> None:
    t_s = np.arange(201) / FS_HZ
    leg = np.linspace(0.0, 0.1, 101)
    p_m = np.concatenate(
        [np.stack([leg, 0 * leg], 1), np.stack([np.full(100, 0.1), leg[1:]], 1)], axis=0
    )
    traj = EndpointTrajectory.from_arrays(t_s, p_m)
    m = movement_measures(traj, _whole(traj))
    assert m.path_length_ratio == pytest.approx(2.0 / math.sqrt(2.0))


def test_initial_direction_error_of_a_perpendicular_start() -> None:
    """Start straight up (+y) toward a target on +x: 90 degrees."""
    t_s = np.arange(101) / FS_HZ
    p_m = np.stack([np.zeros(101), 0.1 * t_s], axis=1)
    traj = EndpointTrajectory.from_arrays(t_s, p_m)
    m = movement_measures(traj, _whole(traj), trial=Trial(0.0, TARGET))
    assert m.initial_direction_error_rad == pytest.approx(math.pi / 2)
    # Straight line start -> target is the x axis; the hand goes to (0, 0.1): mean distance 0.05.
    assert m.mean_path_deviation_m == pytest.approx(0.05)
    assert m.endpoint_error_m == pytest.approx(math.hypot(0.1, 0.1))


def test_deviation_from_a_parallel_reference_path() -> None:
    traj = _straight_line(0.1)
    path = np.array([[0.0, 0.01], [0.2, 0.01]])
    m = movement_measures(
        traj, _whole(traj), trial=Trial(0.0, np.array([0.1, 0.01]), reference_path_m=path)
    )
    assert m.mean_path_deviation_m == pytest.approx(0.01)
    assert m.endpoint_error_m == pytest.approx(0.01)


def test_force_and_assisted_share() -> None:
    n = 101
    t_s = np.arange(n) / FS_HZ
    p_m = np.stack([0.1 * t_s, np.zeros(n)], axis=1)
    force_n = np.tile([3.0, 4.0], (n, 1))  # |F| = 5 N
    force_n[50] = [0.0, 10.0]
    assisted = t_s < 0.5 - 1e-9  # first half of the intervals
    traj = EndpointTrajectory.from_arrays(t_s, p_m, force_n=force_n, assisted=assisted)
    m = movement_measures(traj, _whole(traj))
    assert m.peak_force_n == pytest.approx(10.0)
    assert m.mean_force_n == pytest.approx(5.0 + 5.0 * 0.01, rel=1e-9)  # one 10 N sample
    assert m.assisted_share == pytest.approx(0.5)


def test_segmentation_finds_two_reaches_and_ignores_a_blip() -> None:
    t1, p1 = reach(ORIGIN, TARGET, t_start_s=0.5, duration_s=1.0, t_total_s=2.5)
    _, p2 = reach(TARGET, ORIGIN, t_start_s=0.5, duration_s=1.0, t_total_s=2.5)
    t_s = np.concatenate([t1, t1 + 2.5])
    p_m = np.concatenate([p1, p2])
    p_m[400:403, 1] += 0.0004  # a 30 ms sensor blip during the rest
    movements = segment_movements(EndpointTrajectory.from_arrays(t_s, p_m))
    assert len(movements) == 2
    for m, t_expected in zip(movements, (0.5, 3.0), strict=True):
        assert m.t_onset_s == pytest.approx(t_expected, abs=0.15)
        assert 0.7 < m.duration_s <= 1.05


def test_trial_measures_reaction_time_and_endpoint_error() -> None:
    t_s, p_m = reach(ORIGIN, np.array([0.1, 0.005]), t_start_s=0.6, duration_s=1.0, t_total_s=2.0)
    traj = EndpointTrajectory.from_arrays(t_s, p_m)
    (m,) = trial_measures(traj, [Trial(0.3, TARGET)])
    assert m.trial_index == 0
    onset = segment_movements(traj)[0].t_onset_s
    assert m.reaction_time_s == pytest.approx(onset - 0.3)
    assert m.reaction_time_s is not None
    assert 0.3 < m.reaction_time_s < 0.5
    assert m.endpoint_error_m == pytest.approx(0.005, abs=5e-4)
    assert m.n_speed_peaks == 1
    assert m.segmentation_version == "1"
    assert m.measures_version == "1"
    assert -2.0 < m.sparc < -1.3


def test_a_trial_without_movement_is_skipped() -> None:
    t_s, p_m = reach(ORIGIN, TARGET, t_start_s=0.5, duration_s=1.0, t_total_s=2.0)
    traj = EndpointTrajectory.from_arrays(t_s, p_m)
    assert len(trial_measures(traj, [Trial(0.0, TARGET), Trial(1.9, ORIGIN)])) == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"onset_speed_m_per_s": 0.01, "offset_speed_m_per_s": 0.02}, "must not exceed onset"),
        ({"onset_speed_m_per_s": 0.0, "offset_speed_m_per_s": 0.0}, "onset speed must be positive"),
        ({"onset_speed_m_per_s": math.nan, "offset_speed_m_per_s": 0.0}, "must be finite"),
        ({"version": ""}, "need a version"),
    ],
)
def test_bad_segmentation_params_are_refused(kwargs: dict[str, object], message: str) -> None:
    base: dict[str, object] = {
        "version": "x",
        "onset_speed_m_per_s": 0.02,
        "offset_speed_m_per_s": 0.01,
        "min_duration_s": 0.1,
        "min_peak_speed_m_per_s": 0.05,
    }
    with pytest.raises(ValueError, match=message):
        SegmentationParams(**(base | kwargs))  # type: ignore[arg-type]


def test_bad_measure_params_and_trajectories_are_refused() -> None:
    with pytest.raises(ValueError, match="must be finite and positive"):
        MeasureParams(version="2", peak_prominence_m_per_s=0.0, initial_direction_time_s=0.1,
                      initial_direction_distance_m=0.02)  # fmt: skip
    with pytest.raises(ValueError, match="strictly increasing"):
        EndpointTrajectory.from_arrays([0.0, 0.0, 1.0], np.zeros((3, 2)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        EndpointTrajectory.from_arrays([0.0, 1.0], [[0.0, 0.0], [np.nan, 0.0]])
    with pytest.raises(ValueError, match="p_m must have shape"):
        EndpointTrajectory.from_arrays([0.0, 1.0], np.zeros((2, 3)))


def _rotation(theta_rad: float) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=30, deadline=None)
@given(
    theta_rad=st.floats(-math.pi, math.pi),
    shift_m=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
    bump_m=st.floats(-0.03, 0.03),
    direction_rad=st.floats(-math.pi, math.pi),
)
def test_measures_are_invariant_to_rotation_and_translation(
    theta_rad: float, shift_m: tuple[float, float], bump_m: float, direction_rad: float
) -> None:
    target = 0.12 * np.array([math.cos(direction_rad), math.sin(direction_rad)])
    t_s, p_m = reach(ORIGIN, target, t_start_s=0.3, duration_s=1.2, t_total_s=2.0)
    normal = np.array([-target[1], target[0]]) / 0.12
    tau = np.clip((t_s - 0.3) / 1.2, 0.0, 1.0)
    p_m = p_m + bump_m * np.sin(np.pi * tau)[:, None] * normal  # a curved reach
    rot, shift = _rotation(theta_rad), np.array(shift_m)
    a = trial_measures(EndpointTrajectory.from_arrays(t_s, p_m), [Trial(0.1, target)])
    b = trial_measures(
        EndpointTrajectory.from_arrays(t_s, p_m @ rot.T + shift), [Trial(0.1, rot @ target + shift)]
    )
    assert len(a) == len(b) == 1
    for name in (
        "movement_time_s", "reaction_time_s", "peak_speed_m_per_s", "mean_speed_m_per_s",
        "path_length_ratio", "initial_direction_error_rad", "endpoint_error_m",
        "mean_path_deviation_m", "sparc", "ldlj",
    ):  # fmt: skip
        assert getattr(b[0], name) == pytest.approx(getattr(a[0], name), rel=1e-6, abs=1e-9)
    assert a[0].n_speed_peaks == b[0].n_speed_peaks == 1


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(0.2, 5.0))
def test_spatial_scaling_laws(scale: float) -> None:
    """Scaling space by c: lengths and speeds scale by c; ratios, angles, smoothness do not."""
    target = np.array([0.1, 0.04])
    t_s, p_m = reach(ORIGIN, target, t_start_s=0.3, duration_s=1.0, t_total_s=1.6)
    p_m = p_m + 0.01 * np.sin(np.pi * np.clip((t_s - 0.3), 0, 1))[:, None] * np.array([0, 1])
    whole = Movement(0, t_s.shape[0] - 1, 0.0, float(t_s[-1]))
    a = movement_measures(EndpointTrajectory.from_arrays(t_s, p_m), whole, trial=Trial(0, target))
    b = movement_measures(
        EndpointTrajectory.from_arrays(t_s, scale * p_m), whole, trial=Trial(0, scale * target)
    )
    for name in ("peak_speed_m_per_s", "path_length_m", "mean_path_deviation_m"):
        assert getattr(b, name) == pytest.approx(scale * getattr(a, name), rel=1e-9)
    # Not the initial direction error: its 2 cm criterion is an absolute distance.
    for name in ("path_length_ratio", "sparc", "ldlj"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-9, abs=1e-9)


def test_defaults_are_version_one() -> None:
    assert SEGMENTATION_V1.version == "1"
    assert MEASURES_V1.version == "1"
