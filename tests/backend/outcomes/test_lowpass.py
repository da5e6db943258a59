"""Segmentation v2 and v3: positions low-passed before the speed is differentiated, because the
recorded encoder positions are quantised (~0.1 mm at the endpoint); v3 filters on a uniform
time grid, because the control loop's readings are not evenly spaced."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.outcomes import (
    SEGMENTATION_V1,
    SEGMENTATION_V2,
    SEGMENTATION_V3,
    EndpointTrajectory,
    Trial,
    session_measures,
)

FS_HZ = 500.0
QUANTUM_M = 1e-4


def reach(
    distance_m: float = 0.06,
    duration_s: float = 1.0,
    quantum_m: float = 0.0,
    jitter_s: float = 0.0,
    seed: int = 0,
) -> EndpointTrajectory:
    """Rest 0.5 s, a minimum-jerk reach along +x, rest 0.5 s; optionally quantised, and
    optionally read at uneven times (each reading up to ``jitter_s`` late: a loop that read
    the motors late in one cycle and on time in the next), the position exact at each."""
    t = np.arange(0.0, duration_s + 1.0, 1.0 / FS_HZ)
    if jitter_s:
        t = t + np.random.default_rng(seed).uniform(0.0, jitter_s, t.shape[0])
    tau = np.clip((t - 0.5) / duration_s, 0.0, 1.0)
    x = 0.3 + distance_m * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    p = np.column_stack([x, np.full_like(x, 0.25)])
    if quantum_m:
        p = np.round(p / quantum_m) * quantum_m
    return EndpointTrajectory.from_arrays(t, p)


def test_lowpass_keeps_a_smooth_reach_and_its_ends() -> None:
    traj = reach()
    smooth = traj.lowpass(10.0)
    assert np.max(np.abs(smooth.p_m - traj.p_m)) < 2e-4  # 0.2 mm on a 6 cm reach
    np.testing.assert_allclose(smooth.p_m[[0, -1]], traj.p_m[[0, -1]], atol=1e-9)
    ramp = EndpointTrajectory.from_arrays(np.arange(50) / FS_HZ, np.outer(np.arange(50), [1e-3, 0]))
    np.testing.assert_allclose(ramp.lowpass(10.0).p_m, ramp.p_m, atol=1e-12)  # odd reflection


def test_lowpass_refuses_a_bad_cutoff() -> None:
    with pytest.raises(ValueError, match="cutoff_hz"):
        reach().lowpass(0.0)


def test_quantised_reach_is_one_smooth_movement_with_v2_and_not_with_v1() -> None:
    traj = reach(quantum_m=QUANTUM_M)
    trial = [Trial(t_appeared_s=0.2, p_target_m=np.array([0.36, 0.25]))]
    v1 = session_measures(traj, trial, segmentation=SEGMENTATION_V1)
    v2 = session_measures(traj, trial, segmentation=SEGMENTATION_V2)
    assert v2.segmentation_version == SEGMENTATION_V2.version == "2"
    (m2,) = v2.movements
    nominal_peak = 1.875 * 0.06 / 1.0
    assert m2.n_speed_peaks == 1
    assert m2.peak_speed_m_per_s == pytest.approx(nominal_peak, rel=0.03)
    assert m2.movement_time_s == pytest.approx(
        session_measures(reach(), trial).movements[0].movement_time_s, abs=0.02
    )
    (m1,) = v1.movements
    # What the raw quantised positions give: false speed peaks and a far too jerky profile.
    assert m1.n_speed_peaks > 5
    assert m1.ldlj < m2.ldlj - 5.0
    clean = session_measures(reach(), trial).movements[0].ldlj
    assert abs(m2.ldlj - clean) < 3.0  # jerk stays the most noise-sensitive measure


def test_v3_is_the_default_and_equals_v2_on_uniform_samples() -> None:
    traj = reach(quantum_m=QUANTUM_M)
    np.testing.assert_array_equal(traj.lowpass(10.0, on_time_grid=True).p_m, traj.lowpass(10.0).p_m)
    trial = [Trial(t_appeared_s=0.2, p_target_m=np.array([0.36, 0.25]))]
    v3 = session_measures(traj, trial)
    assert v3.segmentation_version == SEGMENTATION_V3.version == "3"
    v2 = session_measures(traj, trial, segmentation=SEGMENTATION_V2)
    assert [dataclasses.replace(m, segmentation_version="2") for m in v3.movements] == list(
        v2.movements
    )


def test_time_grid_lowpass_keeps_a_ramp_read_at_uneven_times() -> None:
    t = np.cumsum(np.random.default_rng(1).uniform(0.5e-3, 3.5e-3, 300))
    ramp = EndpointTrajectory.from_arrays(t, np.column_stack([0.3 + 0.1 * t, 0.25 - 0.05 * t]))
    np.testing.assert_allclose(ramp.lowpass(10.0, on_time_grid=True).p_m, ramp.p_m, atol=1e-12)
    # the filter in samples bends it wherever the spacing changes
    assert np.max(np.abs(ramp.lowpass(10.0).p_m - ramp.p_m)) > 1e-5


def test_uneven_readings_give_one_smooth_movement_with_v3_not_with_v2() -> None:
    """What the control loop records on a busy machine: readings up to 2 ms late (the
    recorded positions are of the recorded times, quantised by the encoder)."""
    trial = [Trial(t_appeared_s=0.2, p_target_m=np.array([0.36, 0.25]))]
    nominal_peak = 1.875 * 0.06 / 1.0
    clean = session_measures(reach(), trial).movements[0]
    for seed in range(5):
        traj = reach(quantum_m=QUANTUM_M, jitter_s=2e-3, seed=seed)
        (m3,) = session_measures(traj, trial).movements
        assert m3.n_speed_peaks == 1, seed
        assert m3.peak_speed_m_per_s == pytest.approx(nominal_peak, rel=0.03)
        assert m3.movement_time_s == pytest.approx(clean.movement_time_s, abs=0.02)
        (m2,) = session_measures(traj, trial, segmentation=SEGMENTATION_V2).movements
        assert m2.n_speed_peaks > 3
        assert m2.peak_speed_m_per_s > 1.5 * nominal_peak


def test_time_grid_lowpass_treats_a_gap_as_two_recordings() -> None:
    """A stretch of lost samples (or a pause between exercise runs) is not bridged: each side
    is filtered alone, with its own odd reflection at the gap."""
    t1 = np.arange(0.0, 0.5, 2e-3)
    t2 = 5.0 + np.arange(0.0, 0.5, 2e-3)
    t = np.concatenate([t1, t2 + np.random.default_rng(2).uniform(0.0, 1e-3, t2.shape[0])])
    x = np.where(t < 1.0, 0.30 + 0.02 * t, 0.40 - 0.02 * (t - 5.0))  # two ramps, 10 cm apart
    traj = EndpointTrajectory.from_arrays(t, np.column_stack([x, np.full_like(x, 0.25)]))
    smooth = traj.lowpass(10.0, on_time_grid=True)
    np.testing.assert_allclose(smooth.p_m, traj.p_m, atol=1e-12)
