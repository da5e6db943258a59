"""Segmentation v2: positions low-passed before the speed is differentiated, because the
recorded encoder positions are quantised (~0.1 mm at the endpoint)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.outcomes import (
    SEGMENTATION_V1,
    SEGMENTATION_V2,
    EndpointTrajectory,
    Trial,
    session_measures,
)

FS_HZ = 500.0
QUANTUM_M = 1e-4


def reach(
    distance_m: float = 0.06, duration_s: float = 1.0, quantum_m: float = 0.0
) -> EndpointTrajectory:
    """Rest 0.5 s, a minimum-jerk reach along +x, rest 0.5 s; optionally quantised."""
    t = np.arange(0.0, duration_s + 1.0, 1.0 / FS_HZ)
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
    v2 = session_measures(traj, trial)  # the default is v2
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
