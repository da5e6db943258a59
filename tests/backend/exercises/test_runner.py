"""The exercise runner: modes, the assist-as-needed rule, events, and the safety properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.exercises import (
    EventKind,
    Exercise,
    ExerciseError,
    ExerciseEvent,
    ExerciseMode,
    ExerciseRunner,
    Prescription,
    ReferenceCommand,
    ReferenceLimits,
    centre_out,
    circle_path,
    figure_eight_path,
    free_exploration,
    line_path,
    trace,
)

CENTRE = (0.0, 0.4)
LIMITS = ReferenceLimits(speed_m_per_s=0.25, accel_m_per_s2=1.0, k_ramp_time_s=1.0)
DT_S = 0.002


def everywhere(x_m: float, y_m: float) -> bool:
    return True


def reaching(n_targets: int = 2) -> Exercise:
    return centre_out(CENTRE, workspace_ok=everywhere, n_targets=n_targets, distance_m=0.1,
                      movement_time_s=1.5, hold_s=0.5, rest_s=0.5, lead_in_s=1.0)  # fmt: skip


def run_kinematic(
    runner: ExerciseRunner, hand: str, *, p0: tuple[float, float] = CENTRE, t_extra_s: float = 0.5
) -> list[ReferenceCommand]:
    """Drive the runner with a hand that is 'still', 'follows' the reference, or is the cue."""
    n = int((runner.exercise.t_total_s + t_extra_s) / DT_S)
    p = p0
    out = []
    for i in range(n):
        cmd = runner.step(i * DT_S, p)
        out.append(cmd)
        if hand == "follows":
            p = cmd.p_ref_m
        elif hand == "cue" and cmd.p_cue_m is not None:
            p = cmd.p_cue_m
    return out


def events(cmds: list[ReferenceCommand], kind: EventKind) -> list[ExerciseEvent]:
    return [e for c in cmds for e in c.events if e.kind is kind]


def test_passive_reference_reaches_every_target_and_logs_events() -> None:
    ex = reaching()
    runner = ExerciseRunner(ex, Prescription(mode=ExerciseMode.PASSIVE), limits=LIMITS)
    cmds = run_kinematic(runner, "still")
    appeared = events(cmds, EventKind.TARGET_APPEARED)
    assert [e.trial_index for e in appeared] == [0, 1, 2, 3]
    assert [e.p_target_m for e in appeared] == [leg.p_target_m for leg in ex.legs]
    assert len(events(cmds, EventKind.STARTED)) == len(events(cmds, EventKind.FINISHED)) == 1
    assert cmds[0].p_ref_m == CENTRE
    assert cmds[0].k_scale == 0.0
    for leg in ex.legs:  # at the end of each hold the reference is at the target
        i = int(leg.t_next_s / DT_S) - 1
        assert math.dist(cmds[i].p_ref_m, leg.p_target_m) < 1e-3
    assert cmds[-1].finished
    assert cmds[-1].trial_index is None
    assert max(c.k_scale for c in cmds) == pytest.approx(1.0)
    assert all(c.assisted for c in cmds if c.trial_index is not None)


def test_a_passive_trial_is_graded_by_completion() -> None:
    """Moved by the arm (assisted all the time), a completed passive figure-eight is a
    completed trial, not the patient's failure."""
    ex = trace(figure_eight_path(CENTRE, 0.05), workspace_ok=everywhere, speed_m_per_s=0.1)
    runner = ExerciseRunner(ex, Prescription(mode=ExerciseMode.PASSIVE), limits=LIMITS)
    ended = events(run_kinematic(runner, "follows"), EventKind.TRIAL_ENDED)
    assert ended
    assert all(e.success for e in ended)
    assert all(e.reason == "completed" for e in ended)
    assert all(e.assisted_share == pytest.approx(1.0) for e in ended)


def test_active_reference_is_the_nearest_path_point() -> None:
    """Hand held 3 cm beside the first leg: the spring pulls only sideways, not along."""
    ex = trace(line_path((0.0, 0.4), (0.2, 0.4)), workspace_ok=everywhere, lead_in_s=0.5)
    runner = ExerciseRunner(ex, Prescription(mode=ExerciseMode.ACTIVE), limits=LIMITS)
    hand = (0.04, 0.43)
    cmd = runner.step(0.0, hand)
    for i in range(1, 2000):
        cmd = runner.step(i * DT_S, hand)
        assert not cmd.assisted
    assert cmd.p_ref_m == pytest.approx((0.04, 0.4), abs=1e-6)


def test_assist_as_needed_leads_a_stalled_patient_and_follows_a_keen_one() -> None:
    prescription = Prescription(mode=ExerciseMode.ASSIST_AS_NEEDED, lag_tolerance_m=0.02)
    ex = reaching(1)
    stalled = run_kinematic(ExerciseRunner(ex, prescription, limits=LIMITS), "still")
    leg0 = ex.legs[0]
    during = [c for i, c in enumerate(stalled) if leg0.t_start_s <= i * DT_S < leg0.t_next_s]
    assert any(c.assisted for c in during)
    assert not during[0].assisted  # within the lag tolerance at first
    # Leading: the reference is lag behind the schedule, ahead of the still hand.
    i_end = int(leg0.t_end_s / DT_S)
    assert math.dist(stalled[i_end].p_ref_m, CENTRE) == pytest.approx(0.08, abs=2e-3)
    ended = events(stalled, EventKind.TRIAL_ENDED)
    assert ended[0].success is False
    assert ended[0].reason == "target not reached"

    keen = run_kinematic(ExerciseRunner(ex, prescription, limits=LIMITS), "cue")
    assert not any(c.assisted for c in keen)
    # A hand that only goes where the reference takes it is assisted all along.
    carried = run_kinematic(ExerciseRunner(ex, prescription, limits=LIMITS), "follows")
    during = [c for i, c in enumerate(carried) if leg0.t_start_s + 0.5 <= i * DT_S < leg0.t_end_s]
    assert all(c.assisted for c in during)


def test_assistance_softens_with_success_within_the_caps() -> None:
    prescription = Prescription(
        mode=ExerciseMode.ASSIST_AS_NEEDED, k_scale_max=0.8, k_scale_min=0.5, k_step_down=0.1
    )
    runner = ExerciseRunner(reaching(4), prescription, limits=LIMITS)
    cmds = run_kinematic(runner, "cue")  # a hand that is always at the target: success
    adapted = events(cmds, EventKind.ASSISTANCE_ADAPTED)
    assert [e.k_scale_from for e in adapted] == pytest.approx([0.8, 0.7, 0.6])
    assert [e.k_scale_to for e in adapted] == pytest.approx([0.7, 0.6, 0.5])
    assert all(e.success for e in adapted)
    assert runner.assistance_k_scale == pytest.approx(0.5)  # the floor holds
    assert max(c.k_scale for c in cmds) <= 0.8 + 1e-12
    assert 0.0 < runner.mean_k_scale < 0.8


def test_assistance_rises_after_failure_up_to_the_cap() -> None:
    prescription = Prescription(
        mode=ExerciseMode.ASSIST_AS_NEEDED, k_scale_max=0.6, k_scale_initial=0.4, k_step_up=0.15
    )
    runner = ExerciseRunner(reaching(2), prescription, limits=LIMITS)
    adapted = events(run_kinematic(runner, "still"), EventKind.ASSISTANCE_ADAPTED)
    # The still hand fails every outward reach (even trials); it is already home on the way back.
    out = [e for e in adapted if e.trial_index is not None and e.trial_index % 2 == 0]
    assert [e.trial_index for e in out] == [0, 2]
    assert all(e.success is False for e in out)
    assert all((e.k_scale_to or 0.0) > (e.k_scale_from or 1.0) for e in out)
    assert out[0].k_scale_to == pytest.approx(0.55)
    assert out[-1].k_scale_to == pytest.approx(0.6)  # 0.45 + 0.15, at the cap
    assert max(e.k_scale_to or 0.0 for e in adapted) <= 0.6


def test_progress_follows_a_figure_eight_through_its_crossing() -> None:
    ex = trace(figure_eight_path(CENTRE, 0.08), workspace_ok=everywhere, speed_m_per_s=0.1)
    runner = ExerciseRunner(ex, Prescription(mode=ExerciseMode.ASSIST_AS_NEEDED), limits=LIMITS)
    cmds = run_kinematic(runner, "cue")
    (ended,) = events(cmds, EventKind.TRIAL_ENDED)
    assert ended.success
    assert ended.assisted_share == 0.0


def test_free_exploration_leaves_the_arm_free() -> None:
    runner = ExerciseRunner(free_exploration(duration_s=2.0), Prescription(
        mode=ExerciseMode.ACTIVE), limits=LIMITS)  # fmt: skip
    cmds = [runner.step(i * DT_S, (0.01 * i * DT_S, 0.4)) for i in range(1500)]
    assert all(c.k_scale == 0.0 and c.p_cue_m is None for c in cmds)
    assert math.dist(cmds[-1].p_ref_m, (0.01 * 1499 * DT_S, 0.4)) < 1e-3


def test_limits_and_inputs_are_enforced() -> None:
    with pytest.raises(ExerciseError, match="speed limit"):
        ExerciseRunner(reaching(), Prescription(mode=ExerciseMode.PASSIVE),
                       limits=ReferenceLimits(speed_m_per_s=0.05))  # fmt: skip
    with pytest.raises(ExerciseError, match="acceleration"):
        ExerciseRunner(reaching(), Prescription(mode=ExerciseMode.PASSIVE),
                       limits=ReferenceLimits(accel_m_per_s2=0.1))  # fmt: skip
    runner = ExerciseRunner(reaching(), Prescription(mode=ExerciseMode.PASSIVE), limits=LIMITS)
    runner.step(1.0, CENTRE)
    with pytest.raises(ExerciseError):
        runner.step(1.1, (math.nan, 0.4))
    with pytest.raises(ExerciseError):
        runner.step(0.5, CENTRE)
    for bad, message in (
        ({"k_scale_max": 1.5}, "k_scale_max <= 1"),
        ({"k_scale_min": 0.9, "k_scale_max": 0.5}, "k_scale_min <= k_scale_initial"),
        ({"lag_tolerance_m": -1.0}, "lag_tolerance_m must be"),
        ({"success_assisted_share": 2.0}, "success_assisted_share must be"),
    ):
        with pytest.raises(ValueError, match=message):
            Prescription(mode=ExerciseMode.PASSIVE, **bad)


EXERCISES = {
    "reach": reaching(2),
    "circle": trace(circle_path(CENTRE, 0.08), workspace_ok=everywhere, speed_m_per_s=0.1),
    "free": free_exploration(duration_s=3.0),
}


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(sorted(EXERCISES)),
    mode=st.sampled_from(list(ExerciseMode)),
    steps=st.lists(
        st.tuples(
            st.one_of(st.just(0.0), st.floats(1e-4, 0.2)),  # dt, with late cycles > max_step
            st.floats(-0.5, 0.5),  # hand x: jumps anywhere
            st.floats(0.0, 0.8),
        ),
        min_size=2,
        max_size=120,
    ),
)
def test_reference_never_jumps_and_stays_finite(
    name: str, mode: ExerciseMode, steps: list[tuple[float, float, float]]
) -> None:
    """SAFETY 4-5: bounded speed and acceleration of the reference, ramped k, finite always."""
    runner = ExerciseRunner(EXERCISES[name], Prescription(mode=mode), limits=LIMITS)
    t = 0.0
    prev = runner.step(t, (steps[0][1], steps[0][2]))
    assert prev.p_ref_m == (steps[0][1], steps[0][2])
    assert prev.k_scale == 0.0
    v_prev = (0.0, 0.0)
    for dt, x, y in steps[1:]:
        t += dt
        cmd = runner.step(t, (x, y))
        h = min(dt, LIMITS.max_step_s)
        assert all(math.isfinite(c) for c in (*cmd.p_ref_m, cmd.k_scale))
        assert math.dist(cmd.p_ref_m, prev.p_ref_m) <= LIMITS.speed_m_per_s * h + 1e-12
        assert 0.0 <= cmd.k_scale <= 1.0
        assert abs(cmd.k_scale - prev.k_scale) <= h / LIMITS.k_ramp_time_s + 1e-12
        if h > 0.0:
            v = ((cmd.p_ref_m[0] - prev.p_ref_m[0]) / h, (cmd.p_ref_m[1] - prev.p_ref_m[1]) / h)
            assert math.dist(v, v_prev) <= LIMITS.accel_m_per_s2 * h + 1e-9
            v_prev = v
        prev = cmd
