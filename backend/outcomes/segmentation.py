"""Movement segmentation with named, versioned thresholds (layer: backend outcomes, pure numpy).

Rule of version "1" (``SEGMENTATION_V1``), on the endpoint speed v (central differences);
version "2" (``SEGMENTATION_V2``) is the same on positions low-passed at 10 Hz first, in
samples; version "3" (``SEGMENTATION_V3``, the default of ``session_measures``) low-passes on a
uniform time grid (right for unevenly spaced samples):

* a movement starts at the first sample with v >= ``onset_speed_m_per_s`` (while at rest);
* it ends at the first later sample with v < ``offset_speed_m_per_s`` (that sample is the
  movement's last one), or at the end of the recording;
* it is kept only if it lasts at least ``min_duration_s`` and its peak speed reaches
  ``min_peak_speed_m_per_s`` (tremor and sensor noise are not movements).

A change of any threshold is a new ``version``: outcome records carry it so that sessions
analysed with different parameters are never compared silently.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from backend.outcomes.trajectory import EndpointTrajectory


@dataclass(frozen=True, slots=True)
class SegmentationParams:
    """Onset/offset thresholds of the movement segmentation (see the module docstring)."""

    version: str
    onset_speed_m_per_s: float
    offset_speed_m_per_s: float
    min_duration_s: float
    min_peak_speed_m_per_s: float
    position_cutoff_hz: float | None = None
    """Low-pass of the positions before anything is computed (``EndpointTrajectory.lowpass``),
    applied by ``session_measures``; None: the raw positions."""
    lowpass_on_time_grid: bool = False
    """The low-pass filters on a uniform time grid (``lowpass(on_time_grid=True)``), not in
    samples: right when the sample intervals are uneven (version 3)."""

    def __post_init__(self) -> None:
        values = (
            self.onset_speed_m_per_s,
            self.offset_speed_m_per_s,
            self.min_duration_s,
            self.min_peak_speed_m_per_s,
        )
        if not self.version:
            raise ValueError("segmentation parameters need a version")
        if not all(math.isfinite(x) and x >= 0.0 for x in values):
            raise ValueError("segmentation thresholds must be finite and non-negative")
        if self.offset_speed_m_per_s > self.onset_speed_m_per_s:
            raise ValueError("offset speed must not exceed onset speed (hysteresis)")
        if self.onset_speed_m_per_s <= 0.0:
            raise ValueError("onset speed must be positive")
        cutoff = self.position_cutoff_hz
        if cutoff is not None and not (math.isfinite(cutoff) and cutoff > 0.0):
            raise ValueError("position_cutoff_hz must be positive (or None)")


#: The clinic's default segmentation: 2 cm/s onset, 1 cm/s offset, >= 150 ms, peak >= 5 cm/s.
SEGMENTATION_V1 = SegmentationParams(
    version="1",
    onset_speed_m_per_s=0.02,
    offset_speed_m_per_s=0.01,
    min_duration_s=0.15,
    min_peak_speed_m_per_s=0.05,
)

#: Version 2: version 1's thresholds on positions low-passed at 10 Hz (the recorded encoder
#: positions are quantised to ~0.1 mm; see ``EndpointTrajectory.lowpass``).
SEGMENTATION_V2 = SegmentationParams(
    version="2",
    onset_speed_m_per_s=0.02,
    offset_speed_m_per_s=0.01,
    min_duration_s=0.15,
    min_peak_speed_m_per_s=0.05,
    position_cutoff_hz=10.0,
)

#: Version 3: version 2 with the low-pass on a uniform time grid. The control loop's readings
#: are not evenly spaced (a late cycle, then an early one); version 2's filter in samples
#: turned each uneven interval into a spurious speed spike (extra speed peaks). The default.
SEGMENTATION_V3 = dataclasses.replace(SEGMENTATION_V2, version="3", lowpass_on_time_grid=True)


@dataclass(frozen=True, slots=True)
class Movement:
    """One segmented movement: sample indices i_onset..i_offset (inclusive) of a trajectory."""

    i_onset: int
    i_offset: int
    t_onset_s: float
    t_offset_s: float

    @property
    def duration_s(self) -> float:
        """Movement time, seconds."""
        return self.t_offset_s - self.t_onset_s


def segment_movements(
    trajectory: EndpointTrajectory, params: SegmentationParams = SEGMENTATION_V1
) -> tuple[Movement, ...]:
    """Movements of a recording by the rule of ``params.version`` (module docstring), in order."""
    speed = trajectory.speed_m_per_s()
    t_s = trajectory.t_s
    found: list[Movement] = []
    i_onset: int | None = None
    for i in range(trajectory.n):
        if i_onset is None:
            if speed[i] >= params.onset_speed_m_per_s:
                i_onset = i
        elif speed[i] < params.offset_speed_m_per_s:
            found.append(_movement(trajectory, i_onset, i))
            i_onset = None
    if i_onset is not None and i_onset < trajectory.n - 1:
        found.append(_movement(trajectory, i_onset, trajectory.n - 1))
    return tuple(
        m
        for m in found
        if m.duration_s >= params.min_duration_s
        and float(speed[m.i_onset : m.i_offset + 1].max()) >= params.min_peak_speed_m_per_s
        and t_s[m.i_offset] > t_s[m.i_onset]
    )


def _movement(trajectory: EndpointTrajectory, i_onset: int, i_offset: int) -> Movement:
    return Movement(
        i_onset=i_onset,
        i_offset=i_offset,
        t_onset_s=float(trajectory.t_s[i_onset]),
        t_offset_s=float(trajectory.t_s[i_offset]),
    )


def movement_in_window(
    movements: Sequence[Movement], t_start_s: float, t_end_s: float
) -> Movement | None:
    """All movements with onset in [t_start_s, t_end_s), merged into one (or None).

    Used per trial (window = target appearance to the next target's appearance): a reach broken
    by a stall into sub-movements stays one movement, and its sub-movements show as speed peaks.
    """
    inside = [m for m in movements if t_start_s <= m.t_onset_s < t_end_s]
    if not inside:
        return None
    return Movement(
        i_onset=inside[0].i_onset,
        i_offset=inside[-1].i_offset,
        t_onset_s=inside[0].t_onset_s,
        t_offset_s=inside[-1].t_offset_s,
    )
