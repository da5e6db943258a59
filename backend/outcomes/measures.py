"""Per-movement outcome measures (layer: backend outcomes, pure numpy).

Every measure of one movement (samples i_onset..i_offset of an ``EndpointTrajectory``):

* movement time MT = t_offset - t_onset, s;
* reaction time RT = t_onset - t_target_appeared, s (negative when the patient anticipated);
* peak speed max v, and mean speed = path length / MT, m/s;
* number of speed peaks: a peak counts when the speed rises by at least
  ``peak_prominence_m_per_s`` above the lowest value since the last counted peak and then falls
  by at least as much; the profile is taken to start and end at rest (0 m/s) around the
  movement, so a constant-speed movement has one peak;
* path length ratio = path length / |p_offset - p_onset| (1 for a straight line; NaN when the
  movement returns to its start);
* initial direction error = |angle between (p_i - p_onset) and (p_target - p_onset)| in [0, π]
  rad, at the first sample i after onset where ``initial_direction_time_s`` has elapsed or the
  hand is ``initial_direction_distance_m`` from p_onset, whichever comes first;
* endpoint error = |p_offset - p_target|, m;
* mean deviation from the path: time-mean distance of the hand to the reference polyline (the
  straight line p_onset -> p_target when no reference path is given), m;
* interaction force: time-mean and peak of |force|, N;
* share of time assisted: fraction of the movement's time with the ``assisted`` flag set (the
  flag of sample i covers [t_i, t_{i+1}));
* SPARC and LDLJ of the speed profile (``backend.outcomes.smoothness``).

Time means use the trapezoidal rule; the recording's own sampling is used as is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.outcomes.geometry import distance_to_polyline_m, path_length_m
from backend.outcomes.segmentation import (
    SEGMENTATION_V1,
    Movement,
    SegmentationParams,
    movement_in_window,
    segment_movements,
)
from backend.outcomes.smoothness import ldlj, sparc
from backend.outcomes.trajectory import EndpointTrajectory, uniform_speed

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MeasureParams:
    """Versioned parameters of the per-movement measures (module docstring)."""

    version: str
    peak_prominence_m_per_s: float
    initial_direction_time_s: float
    initial_direction_distance_m: float
    sparc_pad_level: int = 4
    sparc_cutoff_hz: float = 10.0
    sparc_amplitude_threshold: float = 0.05

    def __post_init__(self) -> None:
        values = (
            self.peak_prominence_m_per_s,
            self.initial_direction_time_s,
            self.initial_direction_distance_m,
            self.sparc_cutoff_hz,
            self.sparc_amplitude_threshold,
        )
        if not self.version:
            raise ValueError("measure parameters need a version")
        if not all(math.isfinite(x) and x > 0.0 for x in values):
            raise ValueError("measure parameters must be finite and positive")
        if self.sparc_pad_level < 0:
            raise ValueError("sparc_pad_level must be >= 0")


#: Defaults: 1 cm/s peak prominence; initial direction at 150 ms or 2 cm; SPARC as published.
MEASURES_V1 = MeasureParams(
    version="1",
    peak_prominence_m_per_s=0.01,
    initial_direction_time_s=0.15,
    initial_direction_distance_m=0.02,
)


@dataclass(frozen=True, slots=True, eq=False)
class Trial:
    """One target of an exercise: when it appeared, where it is, and the path to follow.

    Attributes:
        t_appeared_s: time the target appeared (the exercise runner's TargetAppeared event), s.
        p_target_m: target position in the base frame, shape (2,), metres.
        reference_path_m: the path the patient should follow, polyline (m, 2), metres; None
            for the straight line from the movement's start to the target.
    """

    t_appeared_s: float
    p_target_m: FloatArray
    reference_path_m: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class MovementMeasures:
    """The measures of one movement (units in the names; None where an input was missing)."""

    segmentation_version: str
    measures_version: str
    trial_index: int | None
    t_onset_s: float
    t_offset_s: float
    movement_time_s: float
    reaction_time_s: float | None
    peak_speed_m_per_s: float
    mean_speed_m_per_s: float
    n_speed_peaks: int
    path_length_m: float
    path_length_ratio: float
    initial_direction_error_rad: float | None
    endpoint_error_m: float | None
    mean_path_deviation_m: float | None
    mean_force_n: float | None
    peak_force_n: float | None
    assisted_share: float | None
    sparc: float
    ldlj: float


def count_speed_peaks(speed_m_per_s: ArrayLike, *, prominence_m_per_s: float) -> int:
    """Number of speed peaks by the hysteresis rule of the module docstring (rest at both ends)."""
    v = np.concatenate(([0.0], np.asarray(speed_m_per_s, dtype=np.float64), [0.0]))
    peaks = 0
    rising = False
    low = high = 0.0
    for x in v:
        if not rising:
            low = min(low, float(x))
            if x >= low + prominence_m_per_s:
                rising, high = True, float(x)
        else:
            high = max(high, float(x))
            if x <= high - prominence_m_per_s:
                peaks += 1
                rising, low = False, float(x)
    return peaks


def time_mean(values: FloatArray, t_s: FloatArray) -> float:
    """Trapezoidal time-mean of samples (n,) over t_s (n,); the value itself when n == 1."""
    if values.shape[0] == 1 or t_s[-1] == t_s[0]:
        return float(values[0])
    return float(np.trapezoid(values, t_s) / (t_s[-1] - t_s[0]))


def assisted_share(assisted: NDArray[np.bool_], t_s: FloatArray) -> float:
    """Fraction of [t_0, t_{n-1}] with the flag set; sample i's flag covers [t_i, t_{i+1})."""
    dt_s = np.diff(t_s)
    total_s = float(np.sum(dt_s))
    return float(np.sum(dt_s[assisted[:-1]]) / total_s) if total_s > 0.0 else 0.0


def initial_direction_error_rad(
    p_m: FloatArray, t_s: FloatArray, p_target_m: FloatArray, params: MeasureParams
) -> float | None:
    """Initial direction error of a movement's samples (n, 2) over t_s (n,), rad in [0, π].

    None when the hand has not moved at the evaluation sample or the target is at the start.
    """
    d_m = np.hypot(*(p_m - p_m[0]).T)
    due = (t_s - t_s[0] >= params.initial_direction_time_s) | (
        d_m >= params.initial_direction_distance_m
    )
    hits = np.flatnonzero(due[1:])
    i = int(hits[0]) + 1 if hits.shape[0] else p_m.shape[0] - 1
    moved = p_m[i] - p_m[0]
    wanted = np.asarray(p_target_m, dtype=np.float64) - p_m[0]
    if not (np.any(moved != 0.0) and np.any(wanted != 0.0)):
        return None
    cross = moved[0] * wanted[1] - moved[1] * wanted[0]
    return abs(math.atan2(float(cross), float(np.dot(moved, wanted))))


def movement_measures(
    trajectory: EndpointTrajectory,
    movement: Movement,
    *,
    trial: Trial | None = None,
    trial_index: int | None = None,
    segmentation: SegmentationParams = SEGMENTATION_V1,
    params: MeasureParams = MEASURES_V1,
) -> MovementMeasures:
    """All measures of one movement (module docstring); the target-related ones need ``trial``."""
    sl = slice(movement.i_onset, movement.i_offset + 1)
    t_s = trajectory.t_s[sl]
    p_m = trajectory.p_m[sl]
    if t_s.shape[0] < 3:
        raise ValueError("a movement needs at least 3 samples")
    speed = trajectory.speed_m_per_s()[sl]
    mt_s = movement.duration_s
    length_m = path_length_m(p_m)
    chord_m = float(np.hypot(*(p_m[-1] - p_m[0])))
    v_uniform, fs_hz = uniform_speed(t_s, speed)

    target = None if trial is None else np.asarray(trial.p_target_m, dtype=np.float64)
    deviation_m: float | None = None
    if trial is not None and target is not None:
        path = trial.reference_path_m if trial.reference_path_m is not None else None
        polyline = path if path is not None else np.stack([p_m[0], target])
        deviation_m = time_mean(distance_to_polyline_m(p_m, polyline), t_s)

    mean_force_n = peak_force_n = None
    if trajectory.force_n is not None:
        f_n = np.hypot(*trajectory.force_n[sl].T)
        mean_force_n, peak_force_n = time_mean(f_n, t_s), float(np.max(f_n))

    return MovementMeasures(
        segmentation_version=segmentation.version,
        measures_version=params.version,
        trial_index=trial_index,
        t_onset_s=movement.t_onset_s,
        t_offset_s=movement.t_offset_s,
        movement_time_s=mt_s,
        reaction_time_s=None if trial is None else movement.t_onset_s - trial.t_appeared_s,
        peak_speed_m_per_s=float(np.max(speed)),
        mean_speed_m_per_s=length_m / mt_s,
        n_speed_peaks=count_speed_peaks(speed, prominence_m_per_s=params.peak_prominence_m_per_s),
        path_length_m=length_m,
        path_length_ratio=length_m / chord_m if chord_m > 0.0 else math.nan,
        initial_direction_error_rad=(
            None if target is None else initial_direction_error_rad(p_m, t_s, target, params)
        ),
        endpoint_error_m=None if target is None else float(np.hypot(*(p_m[-1] - target))),
        mean_path_deviation_m=deviation_m,
        mean_force_n=mean_force_n,
        peak_force_n=peak_force_n,
        assisted_share=(
            None if trajectory.assisted is None else assisted_share(trajectory.assisted[sl], t_s)
        ),
        sparc=sparc(
            v_uniform,
            fs_hz=fs_hz,
            pad_level=params.sparc_pad_level,
            cutoff_hz=params.sparc_cutoff_hz,
            amplitude_threshold=params.sparc_amplitude_threshold,
        ),
        ldlj=ldlj(v_uniform, fs_hz=fs_hz),
    )


def trial_measures(
    trajectory: EndpointTrajectory,
    trials: Sequence[Trial],
    *,
    segmentation: SegmentationParams = SEGMENTATION_V1,
    params: MeasureParams = MEASURES_V1,
) -> tuple[MovementMeasures, ...]:
    """Measures per trial: the movements with onset between the trial's target appearance and
    the next one's (merged, see ``movement_in_window``); trials without a movement are skipped.
    """
    movements = segment_movements(trajectory, segmentation)
    ends_s = [tr.t_appeared_s for tr in trials[1:]] + [math.inf]
    out: list[MovementMeasures] = []
    for k, (trial, t_end_s) in enumerate(zip(trials, ends_s, strict=True)):
        movement = movement_in_window(movements, trial.t_appeared_s, t_end_s)
        if movement is not None and movement.i_offset - movement.i_onset >= 2:
            out.append(
                movement_measures(
                    trajectory,
                    movement,
                    trial=trial,
                    trial_index=k,
                    segmentation=segmentation,
                    params=params,
                )
            )
    return tuple(out)
