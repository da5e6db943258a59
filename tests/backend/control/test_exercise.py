"""Exercises in the control process: the runner moves and scales the spring, the virtual patient
performs them on the simulated arm, and every refusal leaves the arm as it was."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

from backend.control import ControlClient, Prescription
from backend.control import messages as m
from backend.control.arm import JointCommand
from backend.control.blackbox import BLACKBOX_DTYPE
from backend.control.config import SafetyLimits
from backend.control.estimator import ArmState, ForceSource
from backend.control.exercise import ExerciseController, ik_scalar, workspace_check
from backend.exercises import (
    ExerciseKind,
    ExerciseMode,
    ExerciseRunner,
    ExerciseSpec,
    ReferenceLimits,
    VirtualPatientParams,
)
from backend.stiffness import Method, map_stiffness, stiffness_matrix
from hardware.arm import DEFAULT_GEOMETRY, forward_kinematics, jacobian
from tests.backend.control.helpers import TOKEN, arm_and_hold, running, sim_config, wait

GEOM = DEFAULT_GEOMETRY
Q0 = (math.radians(30.0), math.radians(30.0))
P0 = tuple(float(v) for v in forward_kinematics(GEOM, np.array(Q0)))


def prescription(method: Method = Method.HYBRID, k_n_per_m: float = 300.0) -> Prescription:
    r = map_stiffness(
        GEOM, np.array(Q0), stiffness_matrix(k_n_per_m, k_n_per_m), (0.0, 0.02), method
    )
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    return Prescription(
        q0_rad=Q0,
        k_n_per_m=((k_n_per_m, 0.0), (0.0, k_n_per_m)),
        method=method,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.0, 0.02),
    )


def reach(mode: ExerciseMode = ExerciseMode.ASSIST_AS_NEEDED, **kw: object) -> ExerciseSpec:
    args: dict[str, object] = {
        "kind": ExerciseKind.REACH,
        "mode": mode,
        "centre_m": (P0[0], P0[1]),
        "n_targets": 2,
        "distance_m": 0.05,
        "movement_time_s": 1.0,
        "hold_s": 0.3,
        "rest_s": 0.3,
        "lead_in_s": 0.5,
        "k_scale_initial": 0.8,
        **kw,
    }
    return ExerciseSpec(**args)  # type: ignore[arg-type]


def drain_rows(client: ControlClient) -> np.ndarray:
    batches = client.drain_blackbox()
    return np.concatenate(batches) if batches else np.zeros(0, dtype=BLACKBOX_DTYPE)


def messages(events: list[m.Event], kind: m.EventKind) -> list[str]:
    return [e.message for e in events if e.kind is kind]


def start_prescription(client: ControlClient, p: Prescription) -> None:
    arm_and_hold(client)
    client.send(m.SetPrescription(session_token=TOKEN, prescription=p))
    wait(client, lambda s: s.prescription is not None and s.ramp_progress >= 1.0)


def test_hybrid_exercise_law_is_the_scaled_cartesian_spring_about_the_reference() -> None:
    """τ = Kp (q_ref − q) + τ_ff equals J(q)ᵀ · k·K · (p_ref − p(q)) exactly (at rest)."""
    p = prescription()
    spec = reach(ExerciseMode.PASSIVE)
    limits = SafetyLimits()
    exercise = spec.build(workspace_check(GEOM, limits, Q0))
    runner = ExerciseRunner(exercise, spec.prescription(), limits=ReferenceLimits())
    ctl = ExerciseController(GEOM, p, spec, exercise, runner)
    q = np.array(Q0) + np.radians([3.0, -2.0])
    p_hand = forward_kinematics(GEOM, q)
    for i in range(400):  # 0.8 s: the scale ramps up, the reference moves off the hand
        state = ArmState(
            t_monotonic_s=i * 0.002,
            q_rad=(float(q[0]), float(q[1])),
            qd_rad_per_s=(0.0, 0.0),
            tau_nm=(0.0, 0.0),
            p_m=(float(p_hand[0]), float(p_hand[1])),
            pd_m_per_s=(0.0, 0.0),
            force_n=(0.0, 0.0),
            force_source=ForceSource.NONE,
            valid=True,
            fresh=True,
        )
        cmd: JointCommand = ctl.command(state)
    rc = ctl.last
    assert rc is not None
    assert 0.3 < rc.k_scale <= 1.0
    assert math.dist(rc.p_ref_m, p_hand) > 1e-4
    q_ref = np.array(cmd.q_des_rad)
    np.testing.assert_allclose(forward_kinematics(GEOM, q_ref), rc.p_ref_m, atol=1e-12)
    tau = np.array(cmd.kp_nm_per_rad) * (q_ref - q) + np.array(cmd.tau_ff_nm)
    k_now = rc.k_scale * np.array(p.k_n_per_m)
    expected = jacobian(GEOM, q).T @ (k_now @ (np.array(rc.p_ref_m) - p_hand))
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cmd.kp_nm_per_rad, rc.k_scale * np.array(p.kp_nm_per_rad))
    np.testing.assert_allclose(
        cmd.kd_nms_per_rad, math.sqrt(rc.k_scale) * np.array(p.kd_nms_per_rad)
    )


def test_scalar_ik_matches_forward_kinematics_on_both_branches() -> None:
    for q in [(0.3, 0.9), (1.2, 0.1), (-0.4, 0.8), (0.5, 2.4)]:
        p = forward_kinematics(GEOM, np.array(q))
        branch = 1.0 if math.cos(q[0] - q[1]) >= 0 else -1.0
        back = ik_scalar(GEOM, float(p[0]), float(p[1]), branch, q)
        assert back is not None
        np.testing.assert_allclose(back, q, atol=1e-12)
    assert ik_scalar(GEOM, 2.0, 0.0, 1.0, (0.0, 0.0)) is None


def test_assist_as_needed_reach_with_a_virtual_patient_end_to_end() -> None:
    cfg = sim_config()
    with running(cfg) as (client, monitor, _beats):
        start_prescription(client, prescription())
        client.drain_events()
        drain_rows(client)
        vp = VirtualPatientParams(weakness=0.4, reaction_time_s=0.2, seed=3)
        client.send(m.StartExercise(session_token=TOKEN, spec=reach(), virtual_patient=vp))
        s = wait(client, lambda s: s.exercise is not None, 3.0)
        assert s.exercise is not None
        assert s.exercise.n_trials == 4
        assert s.exercise.virtual_patient
        assert s.exercise.mode is ExerciseMode.ASSIST_AS_NEEDED
        s = wait(client, lambda s: s.exercise is not None and s.exercise.finished, 15.0)
        assert s.armed
        assert not s.latched_faults
        ex = s.exercise
        assert ex is not None
        assert ex.trials_ended == 4
        assert 0.0 < ex.mean_k_scale <= 1.0
        time.sleep(0.3)
        events = client.drain_events()
        rows = drain_rows(client)
        log = messages(events, m.EventKind.EXERCISE)
        assert log[0].startswith("exercise started: reach, assist_as_needed, 4 trials")
        ended = re.compile(r"^trial \d+ (succeeded|did not succeed): ")
        assert sum(bool(ended.match(x)) for x in log) == 4, log
        assert "exercise finished" in log
        adaptations = [x for x in log if x.startswith("assistance adapted")]
        assert len(adaptations) >= 1, log  # every trial's verdict moves the scale (0.8 start)
        # The black box carries the exercise: trials 0..3, targets 5 cm from the centre,
        # the scale within its caps and the reference never jumping.
        ex_rows = rows[rows["trial_index"] >= 0]
        assert set(np.unique(ex_rows["trial_index"])) == {0, 1, 2, 3}
        out = ex_rows[ex_rows["trial_index"] == 0]
        np.testing.assert_allclose(np.hypot(*(out["p_cue_m"][0] - np.array(P0))), 0.05, atol=1e-6)
        k = rows["k_scale"][np.isfinite(rows["p_ref_m"][:, 0])]
        assert k.min() >= 0.0
        assert k.max() <= 1.0
        ref = rows["p_ref_m"][np.isfinite(rows["p_ref_m"][:, 0])]
        steps = np.hypot(*np.diff(ref, axis=0).T)
        assert steps.max() < 0.25 * 0.05 + 1e-9  # speed limit × capped step, never a jump
        # The patient moved the hand: it came within 1.5 cm of the first target.
        hand_to_target = np.hypot(*(out["p_m"] - out["p_cue_m"]).T)
        assert hand_to_target.min() < 0.015
        assert monitor.violations(cfg.limits) == []

        # A finished exercise still holds its last target; a new one may replace it.
        client.send(m.StartExercise(session_token=TOKEN, spec=reach(ExerciseMode.ACTIVE)))
        s = wait(client, lambda s: s.exercise is not None and not s.exercise.finished, 3.0)
        assert s.exercise is not None
        assert s.exercise.mode is ExerciseMode.ACTIVE
        time.sleep(1.0)  # the hand moves off the reference point (the patient is gone)
        client.send(m.SetExternalForce(f_on_arm_n=(0.0, 6.0)))
        time.sleep(0.5)
        # Stop: the spring glides back to the prescription's reference point, then the
        # prescription runs (never a pull back at once).
        client.send(m.SetExternalForce(f_on_arm_n=(0.0, 0.0)))
        client.send(m.StopExercise(session_token=TOKEN))
        s = wait(client, lambda s: s.exercise is None, 3.0)
        assert s.mode.value == "stiffness_hybrid"
        assert s.armed
        s = wait(
            client,
            lambda s: math.dist(s.command.q_des_rad, Q0) < 1e-9 and s.ramp_progress >= 1.0,
            10.0,
        )
        time.sleep(0.5)
        events = client.drain_events()
        log = messages(events, m.EventKind.EXERCISE)
        modes = messages(events, m.EventKind.MODE)
        assert any(x.startswith("exercise stopped: replaced by a new exercise") for x in log)
        assert any(x.startswith("exercise stopped: stopped by the therapist") for x in log)
        assert any(x.startswith("returning to the reference point at 5 cm/s") for x in modes)
        assert "back at the reference point: prescription running" in modes
        rows = drain_rows(client)
        glide = rows[np.isfinite(rows["p_ref_m"][:, 0]) & (rows["trial_index"] == -1)]
        assert len(glide) > 10  # the glide is recorded, but as no trial of the patient's
        consecutive = np.diff(glide["cycle"].astype(np.int64)) == 1
        steps = np.hypot(*np.diff(glide["p_ref_m"], axis=0).T)[consecutive]
        assert steps.max() <= 0.05 * 0.05 + 1e-9  # never faster than the glide's limits
        last = client.latest_state()
        assert last is not None
        assert math.dist(last.p_m, P0) < 0.005
        assert monitor.violations(cfg.limits) == []


def test_refusals_change_nothing() -> None:
    cfg = sim_config()
    with running(cfg) as (client, _monitor, _beats):
        wait(client, lambda s: s.lease_held)
        client.send(m.StartExercise(session_token=TOKEN, spec=reach()))
        time.sleep(0.1)
        arm_and_hold(client)  # armed, HOLD: no stiffness prescription yet
        client.send(m.StartExercise(session_token=TOKEN, spec=reach()))
        client.send(m.StopExercise(session_token=TOKEN))
        time.sleep(0.2)
        rejected = messages(client.drain_events(), m.EventKind.COMMAND_REJECTED)
        assert "StartExercise: not armed" in rejected
        assert "StartExercise: no stiffness prescription is running" in rejected
        assert "StopExercise: no exercise is running" in rejected

        client.send(m.SetPrescription(session_token=TOKEN, prescription=prescription()))
        wait(client, lambda s: s.prescription is not None and s.ramp_progress >= 1.0)
        far = reach(centre_m=(0.0, 0.53))  # beyond the reach of the arm (r > 0.515 m)
        client.send(m.StartExercise(session_token="someone-else", spec=reach()))
        client.send(m.StartExercise(session_token=TOKEN, spec=far))
        time.sleep(0.2)
        rejected = messages(client.drain_events(), m.EventKind.COMMAND_REJECTED)
        assert "StartExercise: the session does not hold the control lease" in rejected
        assert any(
            r.startswith("StartExercise:") and "outside the workspace" in r for r in rejected
        )
        s = client.latest_state()
        assert s is not None
        assert s.exercise is None
        assert s.mode.value == "stiffness_hybrid"

        client.send(m.StartExercise(session_token=TOKEN, spec=reach(ExerciseMode.ACTIVE)))
        wait(client, lambda s: s.exercise is not None, 3.0)
        client.send(m.StartExercise(session_token=TOKEN, spec=reach()))
        client.send(
            m.SetPrescription(session_token=TOKEN, prescription=prescription(k_n_per_m=400.0))
        )
        time.sleep(0.2)
        rejected = messages(client.drain_events(), m.EventKind.COMMAND_REJECTED)
        assert "StartExercise: an exercise is already running: stop it first" in rejected
        assert "SetPrescription: an exercise is running: stop it first" in rejected

        # An e-stop ends it like everything else, with its log line.
        client.send(m.EStop(source="test"))
        s = wait(client, lambda s: not s.armed and s.exercise is None, 3.0)
        time.sleep(0.1)
        log = messages(client.drain_events(), m.EventKind.EXERCISE)
        assert any(x.startswith("exercise stopped: safe state") for x in log)


@pytest.mark.parametrize("method", [Method.PAPER, Method.HYBRID])
def test_passive_mode_carries_a_limp_hand_to_the_targets(method: Method) -> None:
    """No voluntary force (weakness 1): a stiff passive reference still takes the hand out."""
    cfg = sim_config()
    with running(cfg) as (client, monitor, _beats):
        start_prescription(client, prescription(method, k_n_per_m=800.0))
        drain_rows(client)
        vp = VirtualPatientParams(weakness=1.0)
        spec = reach(ExerciseMode.PASSIVE, n_targets=1, k_scale_initial=None)
        client.send(m.StartExercise(session_token=TOKEN, spec=spec, virtual_patient=vp))
        wait(client, lambda s: s.exercise is not None and s.exercise.finished, 10.0)
        rows = drain_rows(client)
        out = rows[rows["trial_index"] == 0]
        assert out["assisted"].all()  # passive: every cycle of a trial is assisted
        err = np.hypot(*(out["p_m"] - out["p_cue_m"]).T)
        assert err.min() < 0.01, err.min()
        assert monitor.violations(cfg.limits) == []


def test_a_prescription_away_from_the_hand_is_glided_to_not_pulled_in() -> None:
    """Armed 8 cm from the prescription's reference point: a 1 s ramp alone would pull with
    up to K·d (and trip the speed limit); the arm glides there at 5 cm/s instead."""
    cfg = sim_config()
    with running(cfg) as (client, monitor, _beats):
        start = (Q0[0] + math.radians(12.0), Q0[1] - math.radians(4.0))
        wait(client, lambda s: s.lease_held)
        client.send(m.InjectFault(session_token=TOKEN, reset_pose_rad=start))
        wait(client, lambda s: math.dist(s.q_rad, start) < 1e-3, 3.0)
        arm_and_hold(client)
        s0 = client.latest_state()
        assert s0 is not None
        assert math.dist(s0.p_m, P0) > 0.05
        client.drain_events()
        client.send(
            m.SetPrescription(session_token=TOKEN, prescription=prescription(k_n_per_m=800.0))
        )
        s = wait(
            client,
            lambda s: math.dist(s.command.q_des_rad, Q0) < 1e-9 and s.ramp_progress >= 1.0,
            15.0,
        )
        assert s.armed
        assert not s.latched_faults
        assert s.exercise is None
        time.sleep(0.5)
        modes = messages(client.drain_events(), m.EventKind.MODE)
        assert "gliding to the prescription's reference point at 5 cm/s" in modes
        assert "back at the reference point: prescription running" in modes
        last = client.latest_state()
        assert last is not None
        assert math.dist(last.p_m, P0) < 0.005
        assert monitor.violations(cfg.limits) == []
