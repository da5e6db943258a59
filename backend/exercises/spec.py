"""An exercise as plain data: what the service validates and the control process runs (layer:
backend exercises, pure).

``ExerciseSpec`` is a small frozen value (numbers and enums only) that crosses the process
boundary in ``StartExercise``; both sides build the same :class:`Exercise` from it with
:meth:`ExerciseSpec.build` (deterministic), so the service can validate a request (422 with
the reason) and draw the targets and path (:func:`exercise_geometry`) without asking the
control process, and the control process never trusts a geometry it did not build itself.

Defaults are a gentle clinical start: 8 centre-out targets 8 cm away, 1.5 s movements; a
6 cm circle at 5 cm/s; one minute of free exploration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import StrEnum

import numpy as np

from backend.exercises.paths import Path, circle_path, figure_eight_path, line_path
from backend.exercises.plan import (
    Exercise,
    ExerciseError,
    ExerciseKind,
    WorkspaceCheck,
    centre_out,
    free_exploration,
    trace,
)
from backend.exercises.runner import ExerciseMode, Prescription

__all__ = ["ExerciseSpec", "PathShape", "exercise_geometry"]

#: Points per drawn path at most (the geometry sent to browsers).
_MAX_DRAWN_POINTS = 241


class PathShape(StrEnum):
    """The path of a TRACE exercise, centred on ``centre_m`` with size ``size_m``."""

    LINE = "line"
    """Horizontal (x) line of half-length ``size_m``, traced out and back."""
    CIRCLE = "circle"
    """Circle of radius ``size_m``, counter-clockwise from its +x point."""
    FIGURE_EIGHT = "figure_eight"
    """Figure eight of half-width ``size_m``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ExerciseSpec:
    """One exercise run, SI units (module docstring).

    Attributes:
        kind: reach (centre-out), trace (a path) or free exploration.
        mode: passive, assist-as-needed or active (``ExerciseMode``).
        centre_m: the centre-out start / the path's centre, base frame, (x, y) m.
        n_targets, distance_m, movement_time_s, hold_s, rest_s, repetitions: reach timing.
        path, size_m, speed_m_per_s, laps: trace path and speed.
        duration_s: free exploration length, s.
        lead_in_s: time at the start before the first target / lap, s.
        k_scale_*, k_step_*, lag_tolerance_m, success_assisted_share, reach_tolerance_m: the
            assistance rule (``backend.exercises.runner.Prescription``).
    """

    kind: ExerciseKind
    mode: ExerciseMode
    centre_m: tuple[float, float]
    n_targets: int = 8
    distance_m: float = 0.08
    movement_time_s: float = 1.5
    hold_s: float = 0.5
    rest_s: float = 1.0
    repetitions: int = 1
    path: PathShape = PathShape.CIRCLE
    size_m: float = 0.06
    speed_m_per_s: float = 0.05
    laps: int = 1
    duration_s: float = 60.0
    lead_in_s: float = 2.0
    k_scale_max: float = 1.0
    k_scale_min: float = 0.2
    k_scale_initial: float | None = None
    k_step_down: float = 0.1
    k_step_up: float = 0.1
    lag_tolerance_m: float = 0.02
    success_assisted_share: float = 0.2
    reach_tolerance_m: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ExerciseError(f"{f.name} must be finite, got {v}")
        if len(self.centre_m) != 2 or not all(math.isfinite(float(c)) for c in self.centre_m):
            raise ExerciseError("centre_m must be two finite numbers (x, y) in metres")
        if not 1 <= self.n_targets <= 32:
            raise ExerciseError(f"n_targets must be within 1..32, got {self.n_targets}")
        if not 1 <= self.repetitions <= 50:
            raise ExerciseError(f"repetitions must be within 1..50, got {self.repetitions}")
        if not 1 <= self.laps <= 50:
            raise ExerciseError(f"laps must be within 1..50, got {self.laps}")
        if not 0.0 < self.duration_s <= 3600.0:
            raise ExerciseError(f"duration_s must be within (0, 3600] s, got {self.duration_s}")
        try:
            self.prescription()
        except ValueError as exc:
            raise ExerciseError(str(exc)) from exc

    def prescription(self) -> Prescription:
        """The runner's assistance rule for this spec."""
        return Prescription(
            mode=self.mode,
            k_scale_max=self.k_scale_max,
            k_scale_min=self.k_scale_min,
            k_scale_initial=self.k_scale_initial,
            k_step_down=self.k_step_down,
            k_step_up=self.k_step_up,
            lag_tolerance_m=self.lag_tolerance_m,
            success_assisted_share=self.success_assisted_share,
            reach_tolerance_m=self.reach_tolerance_m,
        )

    def trace_path(self) -> Path:
        """The TRACE path of this spec."""
        cx, cy = self.centre_m
        if self.path is PathShape.LINE:
            return line_path((cx - self.size_m, cy), (cx + self.size_m, cy))
        if self.path is PathShape.CIRCLE:
            return circle_path((cx, cy), self.size_m)
        return figure_eight_path((cx, cy), self.size_m)

    def build(self, workspace_ok: WorkspaceCheck) -> Exercise:
        """The exercise (``ExerciseError`` naming the reason when it cannot run)."""
        if self.kind is ExerciseKind.FREE:
            return free_exploration(duration_s=self.duration_s)
        if self.kind is ExerciseKind.REACH:
            return centre_out(
                self.centre_m,
                workspace_ok=workspace_ok,
                n_targets=self.n_targets,
                distance_m=self.distance_m,
                movement_time_s=self.movement_time_s,
                hold_s=self.hold_s,
                rest_s=self.rest_s,
                repetitions=self.repetitions,
                lead_in_s=self.lead_in_s,
            )
        if self.size_m <= 0.0:
            raise ExerciseError(f"size_m must be positive, got {self.size_m}")
        return trace(
            self.trace_path(),
            workspace_ok=workspace_ok,
            speed_m_per_s=self.speed_m_per_s,
            laps=self.laps,
            lead_in_s=self.lead_in_s,
        )


def exercise_geometry(exercise: Exercise) -> dict[str, object]:
    """What to draw, JSON-ready, metres: ``targets_m`` [[x, y], ...], ``paths_m`` (each a list of
    [x, y], at most ~240 points), ``n_trials`` and ``duration_s``."""
    paths: list[list[list[float]]] = []
    seen: set[tuple[float, ...]] = set()
    for leg in exercise.legs:
        path = leg.path
        ends = sorted([path.start_m, path.end_m])  # out and back are one drawn path
        key = (*(round(c, 6) for p in ends for c in p), round(path.length_m, 6))
        if key in seen:
            continue
        seen.add(key)
        pts = path.points_m
        step = max(1, math.ceil(len(pts) / _MAX_DRAWN_POINTS))
        idx = list(range(0, len(pts), step))
        if idx[-1] != len(pts) - 1:
            idx.append(len(pts) - 1)
        paths.append([[float(pts[i, 0]), float(pts[i, 1])] for i in idx])
        if len(paths) >= 64:
            break
    targets = np.asarray(exercise.targets_m, dtype=np.float64).reshape(-1, 2)
    return {
        "targets_m": [[float(x), float(y)] for x, y in targets],
        "paths_m": paths,
        "n_trials": len(exercise.legs),
        "duration_s": float(exercise.t_total_s),
    }
