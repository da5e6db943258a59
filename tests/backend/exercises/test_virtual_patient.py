"""The virtual patient on a simulated point mass: it reaches; the reference drives a weak arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.exercises import (
    EventKind,
    ExerciseMode,
    ExerciseRunner,
    Prescription,
    ReferenceLimits,
    VirtualPatient,
    VirtualPatientParams,
    centre_out,
)
from backend.outcomes import EndpointTrajectory, Measure, Trial, session_measures
from tests.backend.exercises._sim import SimResult, simulate

CENTRE = (0.0, 0.4)
LIMITS = ReferenceLimits()


def run(mode: ExerciseMode, weakness: float, *, noise_n: float = 0.0, seed: int = 1) -> SimResult:
    exercise = centre_out(
        CENTRE, workspace_ok=lambda x, y: True, n_targets=4, distance_m=0.1,
        movement_time_s=1.5, hold_s=0.8, rest_s=0.8, lead_in_s=1.0,
    )  # fmt: skip
    runner = ExerciseRunner(exercise, Prescription(mode=mode), limits=LIMITS)
    patient = VirtualPatient(
        VirtualPatientParams(weakness=weakness, reaction_time_s=0.3, noise_force_n=noise_n,
                             seed=seed)
    )  # fmt: skip
    return simulate(runner, patient, p0_m=CENTRE)


def distances_at_hold_ends(result: SimResult) -> list[float]:
    appeared = [e for e in result.events if e.kind is EventKind.TARGET_APPEARED]
    ended = [e for e in result.events if e.kind is EventKind.TRIAL_ENDED]
    out = []
    for a, e in zip(appeared, ended, strict=True):
        i = int(np.searchsorted(result.t_s, e.t_s)) - 1
        assert a.p_target_m is not None
        out.append(math.dist(tuple(result.p_m[i]), a.p_target_m))
    return out


def test_healthy_patient_reaches_every_target_in_active_mode() -> None:
    result = run(ExerciseMode.ACTIVE, weakness=0.0)
    assert max(distances_at_hold_ends(result)) < 0.005
    assert not result.assisted.any()


def test_weak_patient_does_not_reach_alone() -> None:
    result = run(ExerciseMode.ACTIVE, weakness=0.9)
    assert max(distances_at_hold_ends(result)) > 0.03


def test_in_passive_mode_the_reference_drives_a_very_weak_arm() -> None:
    result = run(ExerciseMode.PASSIVE, weakness=1.0)
    assert max(distances_at_hold_ends(result)) < 0.005


def test_assist_as_needed_helps_the_weak_more_than_the_healthy() -> None:
    weak = run(ExerciseMode.ASSIST_AS_NEEDED, weakness=0.8)
    healthy = run(ExerciseMode.ASSIST_AS_NEEDED, weakness=0.0)
    assert weak.assisted.mean() > healthy.assisted.mean() + 0.1
    assert max(distances_at_hold_ends(weak)) < 0.02  # the leading reference brings them there


def test_noise_is_seeded() -> None:
    a = run(ExerciseMode.ACTIVE, weakness=0.2, noise_n=1.0, seed=7)
    b = run(ExerciseMode.ACTIVE, weakness=0.2, noise_n=1.0, seed=7)
    c = run(ExerciseMode.ACTIVE, weakness=0.2, noise_n=1.0, seed=8)
    np.testing.assert_array_equal(a.p_m, b.p_m)
    assert not np.array_equal(a.p_m, c.p_m)


def test_bad_parameters_are_refused() -> None:
    for bad, message in (
        ({"weakness": 1.5}, "weakness must be within"),
        ({"reaction_time_s": -0.1}, "reaction_time_s must be finite and non-negative"),
        ({"mean_speed_m_per_s": 0.0}, "mean_speed_m_per_s must be finite and positive"),
    ):
        with pytest.raises(ValueError, match=message):
            VirtualPatientParams(**bad)  # type: ignore[arg-type]


def test_simulated_session_gives_outcome_measures() -> None:
    """Exercise -> recording -> outcome measures, end to end without hardware."""
    result = run(ExerciseMode.ACTIVE, weakness=0.0)
    trajectory = EndpointTrajectory.from_arrays(
        result.t_s, result.p_m, force_n=result.force_n, assisted=result.assisted
    )
    trials = [
        Trial(e.t_s, np.array(e.p_target_m))
        for e in result.events
        if e.kind is EventKind.TARGET_APPEARED and e.p_target_m is not None
    ]
    session = session_measures(trajectory, trials)
    values = session.values()
    assert len(session.movements) == 8
    # The model's 0.3 s plus the time its minimum-jerk speed takes to pass the 2 cm/s onset.
    assert 0.3 < values[Measure.REACTION_TIME] < 0.55
    assert values[Measure.ENDPOINT_ERROR] < 0.005
    assert values[Measure.PATH_LENGTH_RATIO] == pytest.approx(1.0, abs=0.05)
    assert values[Measure.N_SPEED_PEAKS] == pytest.approx(1.0)
    assert values[Measure.ASSISTED_SHARE] == 0.0
    assert values[Measure.WORKSPACE_AREA] == pytest.approx(0.02, rel=0.1)  # square of diagonal 0.2
    assert -2.0 < values[Measure.SPARC] < -1.3
