"""SPARC and LDLJ: the published test vector, scale invariance, refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.outcomes import ldlj, sparc

FS_HZ = 100.0


def _published_profile() -> np.ndarray:
    t_s = np.arange(-1.0, 1.0, 0.01)  # -1.00, -0.99, ..., 0.99: 200 samples
    assert t_s.shape == (200,)
    return np.exp(-5.0 * t_s**2)


def test_sparc_reproduces_published_vector() -> None:
    assert sparc(_published_profile(), fs_hz=FS_HZ) == pytest.approx(-1.41403, abs=5e-6)


def test_ldlj_reproduces_published_vector() -> None:
    assert ldlj(_published_profile(), fs_hz=FS_HZ) == pytest.approx(-5.81636, abs=5e-6)


def test_sparc_defaults_are_the_published_settings() -> None:
    v = _published_profile()
    explicit = sparc(v, fs_hz=FS_HZ, pad_level=4, cutoff_hz=10.0, amplitude_threshold=0.05)
    assert sparc(v, fs_hz=FS_HZ) == explicit


def test_a_two_bump_profile_is_less_smooth_than_one_bump() -> None:
    t_s = np.arange(-1.0, 1.0, 0.01)
    one = np.exp(-5.0 * t_s**2)
    two = np.exp(-40.0 * (t_s - 0.4) ** 2) + np.exp(-40.0 * (t_s + 0.4) ** 2)
    assert sparc(two, fs_hz=FS_HZ) < sparc(one, fs_hz=FS_HZ)
    assert ldlj(two, fs_hz=FS_HZ) < ldlj(one, fs_hz=FS_HZ)


def test_jerk_free_profile_has_infinite_ldlj() -> None:
    assert ldlj(np.full(50, 0.2), fs_hz=FS_HZ) == math.inf


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (np.zeros(10), "identically zero"),
        (np.array([1.0, np.nan, 1.0]), "NaN or infinite"),
        (np.ones((3, 2)), "1-D profile"),
    ],
)
def test_bad_profiles_are_refused(bad: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        sparc(bad, fs_hz=FS_HZ)
    with pytest.raises(ValueError, match=message):
        ldlj(bad, fs_hz=FS_HZ)


def test_bad_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="fs_hz must be finite and positive"):
        ldlj(np.ones(5), fs_hz=0.0)


def _bell(duration_s: float, amplitude: float) -> np.ndarray:
    """The published bell stretched to `duration_s` (published: 2 s) and scaled in amplitude."""
    t_s = np.arange(round(duration_s * FS_HZ)) / FS_HZ - duration_s / 2.0
    return amplitude * np.exp(-5.0 * (2.0 * t_s / duration_s) ** 2)


@settings(max_examples=40, deadline=None)
@given(amplitude=st.floats(1e-3, 1e3))
def test_amplitude_invariance(amplitude: float) -> None:
    v = _bell(2.0, 1.0)
    assert sparc(amplitude * v, fs_hz=FS_HZ) == pytest.approx(sparc(v, fs_hz=FS_HZ), abs=1e-9)
    assert ldlj(amplitude * v, fs_hz=FS_HZ) == pytest.approx(ldlj(v, fs_hz=FS_HZ), abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(duration_s=st.floats(1.0, 4.0), amplitude=st.floats(0.01, 10.0))
def test_time_scaling_invariance(duration_s: float, amplitude: float) -> None:
    """Stretching the bell in time changes SPARC and LDLJ only by discretisation."""
    v = _bell(duration_s, amplitude)
    assert sparc(v, fs_hz=FS_HZ) == pytest.approx(-1.41403, abs=0.01)
    assert ldlj(v, fs_hz=FS_HZ) == pytest.approx(-5.81636, abs=0.02)
