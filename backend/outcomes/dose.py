"""Therapy dose of exercise runs: repetitions, exercise time, moving time and assisted time
(layer: backend outcomes, pure numpy).

Rule of version "1" (``DOSE_V1``), over the recorded rows of one exercise run:

* **exercise time**: the sum of the intervals between consecutive samples; an interval longer
  than ``max_interval_s`` (lost samples, a pause) counts as nothing;
* **moving (active) time**: the part of the exercise time in which the hand's speed, on
  positions low-passed at 10 Hz on a uniform time grid (as the segmentation's version 3), is
  at least ``moving_speed_m_per_s`` = 2 cm/s (the segmentation's onset speed: below it the
  hand rests, or trembles); each interval counts when the speed at its start is at or above
  the threshold;
* **assisted time**: the part of the exercise time in which the exercise runner's
  ``assisted`` flag was set (the reference was leading the patient: passive guidance, or
  assist-as-needed help);
* **repetitions**: given by the caller (the trials the control process ended: one reach, or
  one lap of a traced path); for free exploration, which has no trials, the movements
  segmented by ``SEGMENTATION_V3``.

A change of any threshold is a new ``version``; stored doses carry it.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from backend.outcomes.segmentation import SEGMENTATION_V3, segment_movements
from backend.outcomes.trajectory import BoolArray, EndpointTrajectory, FloatArray

__all__ = [
    "DOSE_V1",
    "Dose",
    "DoseParams",
    "dose_by_kind",
    "dose_by_week",
    "run_dose",
    "week_start",
]


@dataclass(frozen=True, slots=True)
class DoseParams:
    """The thresholds of the dose rule (module docstring)."""

    version: str
    moving_speed_m_per_s: float
    position_cutoff_hz: float
    max_interval_s: float


#: Moving: at least 2 cm/s on positions low-passed at 10 Hz; gaps over 0.1 s are not counted.
DOSE_V1 = DoseParams(
    version="1",
    moving_speed_m_per_s=SEGMENTATION_V3.onset_speed_m_per_s,
    position_cutoff_hz=10.0,
    max_interval_s=0.1,
)


@dataclass(frozen=True, slots=True)
class Dose:
    """A dose: counts and durations in seconds (sums of runs, sessions or weeks)."""

    runs: int = 0
    repetitions: int = 0
    exercise_time_s: float = 0.0
    active_time_s: float = 0.0
    assisted_time_s: float = 0.0

    def __add__(self, other: Dose) -> Dose:
        return Dose(
            runs=self.runs + other.runs,
            repetitions=self.repetitions + other.repetitions,
            exercise_time_s=self.exercise_time_s + other.exercise_time_s,
            active_time_s=self.active_time_s + other.active_time_s,
            assisted_time_s=self.assisted_time_s + other.assisted_time_s,
        )

    def as_dict(self) -> dict[str, float | int]:
        """The fields by name (JSON-ready)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def run_dose(
    t_s: FloatArray,
    p_m: FloatArray,
    assisted: BoolArray,
    *,
    repetitions: int | None,
    params: DoseParams = DOSE_V1,
) -> Dose:
    """The dose of one exercise run from its rows: sample times ``t_s`` (n,) s, strictly
    increasing; hand positions ``p_m`` (n, 2) m in the base frame; ``assisted`` flags (n,).
    ``repetitions`` None: count the segmented movements (free exploration)."""
    n = int(t_s.shape[0])
    if n < 2:
        return Dose(runs=1, repetitions=repetitions or 0)
    dt_s = np.diff(t_s)
    counted = dt_s <= params.max_interval_s
    interval_s = np.where(counted, dt_s, 0.0)
    trajectory = EndpointTrajectory(t_s=t_s, p_m=p_m, assisted=assisted).lowpass(
        params.position_cutoff_hz, on_time_grid=True
    )
    speed = trajectory.speed_m_per_s()
    moving = speed[:-1] >= params.moving_speed_m_per_s
    if repetitions is None:
        repetitions = len(segment_movements(trajectory, SEGMENTATION_V3))
    return Dose(
        runs=1,
        repetitions=int(repetitions),
        exercise_time_s=float(interval_s.sum()),
        active_time_s=float(interval_s[moving].sum()),
        assisted_time_s=float(interval_s[assisted[:-1]].sum()),
    )


def dose_by_kind(runs: Iterable[tuple[str, Dose]]) -> dict[str, Dose]:
    """Sums per exercise kind of ``(kind, dose)`` pairs, kinds in first-seen order."""
    out: dict[str, Dose] = {}
    for kind, dose in runs:
        out[kind] = out.get(kind, Dose()) + dose
    return out


def week_start(day: dt.date) -> dt.date:
    """The Monday of ``day``'s ISO week."""
    return day - dt.timedelta(days=day.weekday())


def dose_by_week(sessions: Sequence[tuple[dt.date, Dose]]) -> list[tuple[dt.date, int, Dose]]:
    """Per ISO week (Monday first): ``(week's Monday, sessions, summed dose)``, in time order,
    from ``(session day, session dose)`` pairs."""
    weeks: dict[dt.date, tuple[int, Dose]] = {}
    for day, dose in sessions:
        monday = week_start(day)
        n, total = weeks.get(monday, (0, Dose()))
        weeks[monday] = (n + 1, total + dose)
    return [(monday, n, total) for monday, (n, total) in sorted(weeks.items())]
