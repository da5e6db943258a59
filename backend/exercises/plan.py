"""What an exercise asks for: legs along paths with their timing (layer: backend exercises).

An ``Exercise`` is a sequence of ``Leg`` s on one time axis τ (seconds since the exercise
started, i.e. since the runner's first step). A leg's target appears at ``t_start_s``; its
nominal progress s_nom(τ) along the leg's path runs for ``duration_s`` (minimum-jerk for
reaches, constant speed for tracing) and then holds at the end for ``hold_s``. Before the first
leg a lead-in (``lead_in_s``) lets the reference travel from wherever the hand is to the start
of the first path, and the stiffness ramp up. Every leg is one trial for the outcome measures
and for the assist-as-needed adaptation.

Builders check every path vertex against a workspace callback (the control process's virtual
walls, for example) and refuse an exercise that leaves the workspace.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.exercises.minimum_jerk import minimum_jerk_fraction
from backend.exercises.paths import Path, line_path

FloatArray = NDArray[np.float64]

#: Workspace check: True when the point (x_m, y_m) in the base frame is allowed.
WorkspaceCheck = Callable[[float, float], bool]


class ExerciseError(ValueError):
    """An exercise that cannot be run as asked (outside the workspace, beyond the limits)."""


class ExerciseKind(StrEnum):
    REACH = "reach"
    TRACE = "trace"
    FREE = "free_exploration"


class Timing(StrEnum):
    """How the nominal progress runs along a leg."""

    MINIMUM_JERK = "minimum_jerk"
    CONSTANT_SPEED = "constant_speed"


@dataclass(frozen=True, slots=True, eq=False)
class Leg:
    """One trial: a path, when its target appears, how long the nominal motion takes, the hold.

    Attributes:
        path: the path to follow; its end is the leg's target.
        t_start_s: exercise time the target appears and the nominal motion starts, s.
        duration_s: duration of the nominal motion, s.
        hold_s: time the nominal stays at the target before the next leg, s.
        timing: minimum-jerk or constant-speed progress.
    """

    path: Path
    t_start_s: float
    duration_s: float
    hold_s: float
    timing: Timing

    @property
    def t_end_s(self) -> float:
        """End of the nominal motion (exercise time), s."""
        return self.t_start_s + self.duration_s

    @property
    def t_next_s(self) -> float:
        """End of the hold: the trial ends, the next leg's target appears, s."""
        return self.t_end_s + self.hold_s

    @property
    def p_target_m(self) -> tuple[float, float]:
        return self.path.end_m

    def s_nominal_m(self, tau_s: float) -> float:
        """Nominal progress along the path at exercise time τ, metres in [0, length]."""
        u = (tau_s - self.t_start_s) / self.duration_s
        if self.timing is Timing.MINIMUM_JERK:
            return self.path.length_m * minimum_jerk_fraction(u)
        return self.path.length_m * min(max(u, 0.0), 1.0)

    @property
    def peak_speed_m_per_s(self) -> float:
        factor = 1.875 if self.timing is Timing.MINIMUM_JERK else 1.0
        return factor * self.path.length_m / self.duration_s

    @property
    def peak_accel_m_per_s2(self) -> float:
        """Peak nominal acceleration; a constant-speed leg starts with a step the runner ramps."""
        if self.timing is Timing.MINIMUM_JERK:
            return (10.0 / math.sqrt(3.0)) * self.path.length_m / self.duration_s**2
        return 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Exercise:
    """A complete exercise.

    Attributes:
        kind: reach, trace or free exploration.
        legs: the trials in time order (empty for free exploration).
        lead_in_s: time before the first leg, s.
        t_total_s: exercise duration (end of the last hold), s.
        targets_m: the distinct targets (reach) or the path's start (trace), shape (k, 2), m;
            empty (0, 2) for free exploration.
    """

    kind: ExerciseKind
    legs: tuple[Leg, ...]
    lead_in_s: float
    t_total_s: float
    targets_m: FloatArray

    def nominal_m(self, tau_s: float) -> tuple[float, float] | None:
        """The nominal reference at exercise time τ (None for free exploration)."""
        if not self.legs:
            return None
        k = self.leg_index(tau_s)
        leg = self.legs[k]
        return leg.path.point_at(leg.s_nominal_m(tau_s))

    def leg_index(self, tau_s: float) -> int:
        """Index of the leg whose target is showing at τ (0 during the lead-in)."""
        k = 0
        while k + 1 < len(self.legs) and tau_s >= self.legs[k + 1].t_start_s:
            k += 1
        return k

    def reference_trajectory_m(self, tau_s: ArrayLike) -> FloatArray:
        """The nominal (passive) reference at exercise times τ (n,), shape (n, 2), metres.

        For display (the 3D view, the dashboard) and for tests; the runner limits it further.
        """
        tau = np.asarray(tau_s, dtype=np.float64).reshape(-1)
        out = np.full((tau.shape[0], 2), np.nan)
        for i, t in enumerate(tau):
            p = self.nominal_m(float(t))
            if p is not None:
                out[i] = p
        return out


def _check_workspace(paths: Sequence[Path], workspace_ok: WorkspaceCheck) -> None:
    for path in paths:
        for x, y in path.points_m:
            if not workspace_ok(float(x), float(y)):
                raise ExerciseError(
                    f"the {path.name} path point (x {100 * x:.1f} cm, y {100 * y:.1f} cm) is "
                    "outside the workspace"
                )


def _positive(**values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0.0):
            raise ExerciseError(f"{name} must be finite and positive, got {v}")


def _non_negative(**values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise ExerciseError(f"{name} must be finite and non-negative, got {v}")


def centre_out_targets_m(
    centre_m: ArrayLike, *, n_targets: int, distance_m: float, start_angle_rad: float = 0.0
) -> FloatArray:
    """n targets evenly spaced on a circle of radius distance around the centre, (n, 2) m;
    target k at angle start_angle + 2πk/n (counter-clockwise from +x of the base frame)."""
    if n_targets < 1:
        raise ExerciseError("n_targets must be >= 1")
    _positive(distance_m=distance_m)
    th = start_angle_rad + 2.0 * math.pi * np.arange(n_targets) / n_targets
    c = np.asarray(centre_m, dtype=np.float64)
    return c + distance_m * np.stack([np.cos(th), np.sin(th)], axis=1)


def centre_out(
    centre_m: ArrayLike,
    *,
    workspace_ok: WorkspaceCheck,
    n_targets: int = 8,
    distance_m: float = 0.10,
    movement_time_s: float = 1.5,
    hold_s: float = 0.5,
    rest_s: float = 1.0,
    repetitions: int = 1,
    start_angle_rad: float = 0.0,
    lead_in_s: float = 2.0,
) -> Exercise:
    """Centre-out reaching: for each target, out (centre -> target, minimum-jerk over
    movement_time_s, hold hold_s) and back (target -> centre, same timing, rest rest_s).
    Targets in order k = 0..n-1, ``repetitions`` times. Legs alternate out / back.
    """
    _positive(movement_time_s=movement_time_s)
    _non_negative(hold_s=hold_s, rest_s=rest_s, lead_in_s=lead_in_s)
    if repetitions < 1:
        raise ExerciseError("repetitions must be >= 1")
    c = np.asarray(centre_m, dtype=np.float64)
    targets = centre_out_targets_m(
        c, n_targets=n_targets, distance_m=distance_m, start_angle_rad=start_angle_rad
    )
    legs: list[Leg] = []
    t = lead_in_s
    for _ in range(repetitions):
        for target in targets:
            for path, pause_s in ((line_path(c, target), hold_s), (line_path(target, c), rest_s)):
                legs.append(Leg(path, t, movement_time_s, pause_s, Timing.MINIMUM_JERK))
                t = legs[-1].t_next_s
    _check_workspace([leg.path for leg in legs[: 2 * n_targets]], workspace_ok)
    return Exercise(ExerciseKind.REACH, tuple(legs), lead_in_s, t, targets)


def trace(
    path: Path,
    *,
    workspace_ok: WorkspaceCheck,
    speed_m_per_s: float = 0.05,
    laps: int = 1,
    pause_s: float = 0.0,
    lead_in_s: float = 2.0,
) -> Exercise:
    """Trace a path (``line_path``, ``circle_path``, ``figure_eight_path``, ...) at a constant
    speed, ``laps`` times (each lap a leg; a line is traced out and back alternately), with
    ``pause_s`` at the end of each lap.
    """
    _positive(speed_m_per_s=speed_m_per_s)
    _non_negative(pause_s=pause_s, lead_in_s=lead_in_s)
    if laps < 1:
        raise ExerciseError("laps must be >= 1")
    _check_workspace([path], workspace_ok)
    closed = math.dist(path.start_m, path.end_m) < 1e-9
    back = path if closed else Path(path.name, path.points_m[::-1].copy())
    legs: list[Leg] = []
    t = lead_in_s
    for lap in range(laps):
        lap_path = path if lap % 2 == 0 else back
        legs.append(
            Leg(lap_path, t, lap_path.length_m / speed_m_per_s, pause_s, Timing.CONSTANT_SPEED)
        )
        t = legs[-1].t_next_s
    start = np.array([path.start_m], dtype=np.float64)
    return Exercise(ExerciseKind.TRACE, tuple(legs), lead_in_s, t, start)


def free_exploration(*, duration_s: float) -> Exercise:
    """Free exploration of the workspace for duration_s: no path, no target."""
    _positive(duration_s=duration_s)
    return Exercise(ExerciseKind.FREE, (), 0.0, duration_s, np.zeros((0, 2)))
