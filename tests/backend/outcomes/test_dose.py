"""The dose rule on trajectories with known answers (backend.outcomes.dose)."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from backend.outcomes.dose import DOSE_V1, Dose, dose_by_kind, dose_by_week, run_dose

FS_HZ = 500.0


def _line(moving_s: float, rest_s: float, speed_m_per_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Rest, then a straight move at constant speed, then rest again (rest_s each side)."""
    n = int((2 * rest_s + moving_s) * FS_HZ) + 1
    t = np.arange(n) / FS_HZ
    s = np.clip(t - rest_s, 0.0, moving_s) * speed_m_per_s
    return t, np.stack([0.1 + s, np.full(n, 0.3)], axis=1)


def test_moving_time_is_the_time_above_the_threshold() -> None:
    t, p = _line(2.0, 1.0, 0.05)
    assisted = (t >= 1.0) & (t < 1.5)
    d = run_dose(t, p, assisted, repetitions=3)
    assert d.runs == 1
    assert d.repetitions == 3
    assert d.exercise_time_s == pytest.approx(4.0, abs=1e-9)
    # the 10 Hz smoothing blurs each end of the move by a few milliseconds only
    assert d.active_time_s == pytest.approx(2.0, abs=0.02)
    assert d.assisted_time_s == pytest.approx(0.5, abs=2 / FS_HZ)


def test_slow_drift_and_tremor_are_not_moving() -> None:
    t, p = _line(2.0, 1.0, 0.5 * DOSE_V1.moving_speed_m_per_s)
    p = p + 0.0002 * np.sin(2 * np.pi * 8.0 * t)[:, None]  # 0.2 mm tremor at 8 Hz
    d = run_dose(t, p, np.zeros(t.shape, dtype=bool), repetitions=0)
    assert d.active_time_s == 0.0
    assert d.assisted_time_s == 0.0


def test_a_gap_in_the_recording_counts_as_nothing() -> None:
    t, p = _line(1.0, 0.5, 0.05)
    t = np.where(t > 1.8, t + 5.0, t)  # 5 s of lost samples near the end, at rest
    d = run_dose(t, p, np.ones(t.shape, dtype=bool), repetitions=1)
    assert d.exercise_time_s == pytest.approx(2.0 - 1 / FS_HZ, abs=1e-9)
    assert d.assisted_time_s == pytest.approx(d.exercise_time_s)


def test_free_exploration_counts_the_segmented_movements() -> None:
    t1, p1 = _line(1.0, 0.5, 0.08)
    t2, p2 = _line(1.0, 0.5, 0.08)
    t = np.concatenate([t1, t1[-1] + 1 / FS_HZ + t2])
    p = np.concatenate([p1, p2 + (p1[-1] - p2[0])])
    d = run_dose(t, p, np.zeros(t.shape, dtype=bool), repetitions=None)
    assert d.repetitions == 2


def test_sums_per_kind_and_per_iso_week() -> None:
    a = Dose(runs=1, repetitions=10, exercise_time_s=60, active_time_s=30, assisted_time_s=5)
    b = Dose(runs=1, repetitions=4, exercise_time_s=40, active_time_s=20, assisted_time_s=10)
    kinds = dose_by_kind([("reach", a), ("trace", b), ("reach", a)])
    assert list(kinds) == ["reach", "trace"]
    assert kinds["reach"] == Dose(2, 20, 120.0, 60.0, 10.0)
    # Sunday 2026-12-20 ends one ISO week; Monday 2026-12-21 starts the next
    weeks = dose_by_week(
        [(dt.date(2026, 12, 20), a), (dt.date(2026, 12, 21), b), (dt.date(2026, 12, 23), a)]
    )
    assert [(w, n) for w, n, _ in weeks] == [(dt.date(2026, 12, 14), 1), (dt.date(2026, 12, 21), 2)]
    assert weeks[1][2].repetitions == 14
