"""The fixed-rate control loop and the control process's entry point (layer: backend control
process; it owns the CAN bus).

Scheduling: absolute deadlines, ``next_due += period`` (never "sleep one period"). The loop
sleeps with ``time.sleep`` until ``spin_s`` before the deadline, then spins on
``time.monotonic``. A cycle that starts more than ``LoopConfig.tolerance_s`` late is an overrun;
when a whole period was missed the schedule skips forward (counted) instead of bursting.

Each cycle: take the replies of the previous exchange → estimate the state (q, q̇, p, ṗ, force)
→ drain the commands → read the device's e-stop button (when configured; never blocks:
:mod:`backend.control.device_estop`) → supervisor (watchdogs, limits, commands) → active
controller → one exchange on the bus (command out, both replies in) → black box, snapshot,
statistics.
An e-stop drained at the start of a cycle, or a press of the device's button read then, makes
that cycle's exchange the safe state.

The loop knows the arm only as the :class:`~backend.control.arm.Arm` protocol; the cycle is the
same code for the real and the simulated arm. Simulation commands (an external force, the rig's
pin, injected faults) are handed to ``arm.simulation`` as they are drained (the real arm has
none: they are rejected); whatever the simulation does in a cycle (an injected stall, the
virtual patient's push) happens inside the arm's exchange, before its frames go out.

:func:`run_control` runs the loop until a stop event is set, in the calling thread (the test /
in-process mode) or as the target of a spawned process (:func:`process_main`).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import multiprocessing
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from backend.control.arm import Arm, ArmReading, JointCommand, make_arm
from backend.control.blackbox import NO_EXERCISE_ROW, BlackBoxBatcher
from backend.control.config import CanArmConfig, ControlConfig, LoopConfig
from backend.control.controllers import ControlMode, ModeManager
from backend.control.device_estop import DeviceEStopMonitor, open_device_estop
from backend.control.estimator import ArmState, estimate_state
from backend.control.estop_flag import EStopFlag, Stopper
from backend.control.messages import (
    ESTOP_FLAG_SOURCE,
    ESTOP_GATE_SOURCE,
    Command,
    DeviceEStopState,
    EStop,
    Event,
    EventKind,
    ExerciseStatus,
    InjectFault,
    LoopStats,
    PinEndpoint,
    Refusal,
    SetExternalForce,
    StateSnapshot,
)
from backend.control.supervisor import Action, CycleTiming, Decision, LimitFlag, Supervisor

__all__ = ["Channels", "ControlLoop", "StopFlag", "process_main", "run_control"]

_log = logging.getLogger(__name__)

_MODES = list(ControlMode)
_ACTIONS = list(Action)
_STATS_WINDOW = 1000
_MAX_COMMANDS_PER_CYCLE = 64


class StopFlag(Protocol):
    """``threading.Event`` or ``multiprocessing.Event``."""

    def is_set(self) -> bool: ...

    def set(self) -> None: ...


@dataclass(frozen=True)
class Channels:
    """The queues between the control process and its client (multiprocessing queues).

    ``commands`` flows in; the other three flow out and are only ever written with
    ``put_nowait`` (a full queue drops the item and counts it: the loop never blocks).
    """

    commands: Any
    snapshots: Any
    events: Any
    blackbox: Any
    ready: Any
    stop: Any
    estop: EStopFlag | None = None
    """A shared, lock-free flag set by :meth:`ControlClient.send` with every ``EStop`` (beside
    the queued command, which carries the source) and by the e-stop gate: the loop checks it at
    every cycle start, so an e-stop never waits behind the command queue's pickling and feeder
    thread (:mod:`backend.control.estop_flag`)."""
    failed: Any = None
    """A shared flag the control process sets (before ``ready``) when it cannot start: its
    STOPPED event says why."""


class _Outbox:
    """Non-blocking writes to the outgoing queues, with drop counters."""

    def __init__(self, channels: Channels) -> None:
        self._ch = channels
        self.events_dropped = 0
        self.snapshots_dropped = 0
        self.blackbox_dropped = 0

    def event(self, e: Event) -> None:
        _log.info("event %d %s: %s", e.seq, e.kind, e.message)
        try:
            self._ch.events.put_nowait(e)
        except queue.Full:
            self.events_dropped += 1

    def snapshot(self, s: StateSnapshot) -> None:
        try:
            self._ch.snapshots.put_nowait(s)
        except queue.Full:
            self.snapshots_dropped += 1

    def blackbox(self, batch: np.ndarray) -> None:
        try:
            self._ch.blackbox.put_nowait(batch)
        except queue.Full:
            self.blackbox_dropped += 1


class ControlLoop:
    """One control loop over one arm.

    Args:
        config: the control configuration.
        arm: the arm (owned: put in the safe state and closed by :meth:`shutdown`); with a
            ``simulation``, the exercises' virtual patients push through it.
        channels: the IPC queues.
        clock: monotonic clock, s.
        device_estop: the device's e-stop button, read every cycle (owned: closed by
            :meth:`shutdown`); None: there is none.
    """

    def __init__(
        self,
        config: ControlConfig,
        arm: Arm,
        channels: Channels,
        *,
        clock: Callable[[], float] = time.monotonic,
        device_estop: DeviceEStopMonitor | None = None,
    ) -> None:
        self.config = config
        self.arm = arm
        self.device_estop = device_estop
        self._ch = channels
        self._clock = clock
        self._out = _Outbox(channels)
        self.modes = ModeManager(config.geometry, config.controller)
        self.simulated = arm.simulation is not None
        self.scheduling = "in-process (the caller's scheduling)"
        self.supervisor = Supervisor(
            config, self.modes, simulated=self.simulated, emit=self._out.event
        )
        period = config.loop.period_s
        self._batch = BlackBoxBatcher(max(8, math.ceil(config.loop.blackbox_period_s / period) * 2))
        self._lateness = np.zeros(_STATS_WINDOW)
        self._work = np.zeros(_STATS_WINDOW)
        self._starts = np.zeros(_STATS_WINDOW)
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self._last_start_s: float | None = None
        self._last_cmd = JointCommand.zero()
        self._last_decision_action = Action.COMMAND
        self._last_flags = 0
        self._next_snapshot_s = 0.0
        self._next_blackbox_s = 0.0
        self._cpu_mark = (time.process_time(), clock())
        self._cpu_share = 0.0
        self._reading: ArmReading = arm.cycle(JointCommand.zero())  # first poll: zero gains
        self.state: ArmState = estimate_state(config.geometry, self._reading)
        if arm.simulation is not None:
            arm.simulation.follow_patient(self.modes, lambda: self.state)

    # ------------------------------------------------------------------ running

    def run(self, stop: StopFlag) -> None:
        """Run cycles on absolute deadlines until ``stop`` is set."""
        period = self.config.loop.period_s
        spin = self.config.loop.spin_s
        tol = self.config.loop.tolerance_s
        button = (
            "no e-stop button on the robot"
            if self.device_estop is None
            else f"e-stop button on {self.device_estop.describe}"
        )
        self.supervisor.emit(
            EventKind.STARTED,
            f"control loop started at {self.config.loop.rate_hz:.0f} Hz "
            f"({'simulated arm' if self.simulated else 'CAN arm'}; {self.scheduling}; "
            f"{button}); motors disarmed",
            self._clock(),
        )
        if self._ch.estop is not None:
            self._ch.estop.start_reading()
        next_due = self._clock() + period
        while not stop.is_set():
            _sleep_until(next_due, spin, self._clock)
            start = self._clock()
            lateness = start - next_due
            next_due += period
            if start > next_due:  # a whole period missed: skip forward rather than burst
                missed = math.ceil((start - next_due) / period)
                self.skipped += missed
                next_due += missed * period
            overran = lateness > tol
            self.overruns += int(overran)
            self.cycle(start, lateness, overran)

    def cycle(self, start_s: float, lateness_s: float = 0.0, overran: bool = False) -> None:
        """One control cycle starting at ``start_s`` (monotonic s)."""
        gap = 0.0 if self._last_start_s is None else start_s - self._last_start_s
        self._last_start_s = start_s
        commands = self._drain_commands(start_s)
        button = (
            DeviceEStopState.NOT_CONFIGURED
            if self.device_estop is None
            else self.device_estop.update(start_s)
        )
        state = estimate_state(self.config.geometry, self._reading)
        self.state = state
        try:
            decision = self.supervisor.step(
                state,
                self._reading.faults,
                commands,
                CycleTiming(overran, gap),
                start_s,
                device_estop=button,
            )
        except Exception as exc:  # noqa: BLE001 - a bug must still end in the safe state
            _log.exception("supervisor raised")
            self.supervisor.latch_internal(f"supervisor raised {exc!r}", start_s)
            decision = Decision(Action.SAFE_STATE, JointCommand.zero(), LimitFlag.NONE)
        self._reading = self._execute(decision)
        self._last_cmd = decision.command
        end = self._clock()
        i = self.cycles % _STATS_WINDOW
        self._lateness[i] = abs(lateness_s)
        self._work[i] = end - start_s
        self._starts[i] = start_s
        self.cycles += 1
        self._record(state, decision, start_s, lateness_s, end - start_s)
        self._publish(state, end)

    def _execute(self, decision: Decision) -> ArmReading:
        self._last_decision_action = decision.action
        try:
            if decision.action is Action.ENABLE:
                return self.arm.enable()
            if decision.action is Action.SAFE_STATE:
                return self.arm.safe_state()
            return self.arm.cycle(decision.command)
        except Exception as exc:  # noqa: BLE001 - never leave the motors commanded after a crash here
            _log.exception("arm exchange raised")
            self.supervisor.latch_internal(f"arm exchange raised {exc!r}", self._clock())
            return self.arm.safe_state()

    def shutdown(self) -> None:
        """Safe state, then close the arm and the e-stop input (never raises)."""
        try:
            self.arm.safe_state()
        finally:
            try:
                self.arm.close()
            except Exception:  # noqa: BLE001 - shutdown path: log and finish closing
                _log.exception("closing the arm failed")
            if self.device_estop is not None:
                self.device_estop.close()

    # ------------------------------------------------------------------ commands

    def _drain_commands(self, now_s: float) -> list[Command]:
        out: list[Command] = []
        flag = self._ch.estop
        stoppers = () if flag is None else flag.take()
        for _ in range(_MAX_COMMANDS_PER_CYCLE):
            try:
                cmd = self._ch.commands.get_nowait()
            except queue.Empty:
                break
            if isinstance(cmd, SetExternalForce | PinEndpoint | InjectFault):
                self._simulation_command(cmd, now_s)
            else:
                out.append(cmd)
        if stoppers and not any(isinstance(c, EStop) for c in out):
            # The service's queued EStop (with its source) is still on its way, or the e-stop
            # gate set the flag (no command follows): stop now without it.
            source = ESTOP_FLAG_SOURCE if Stopper.SERVICE in stoppers else ESTOP_GATE_SOURCE
            out.append(EStop(source=source, issued_monotonic_s=now_s))
        return out

    def _simulation_command(
        self, cmd: SetExternalForce | PinEndpoint | InjectFault, now_s: float
    ) -> None:
        simulation = self.arm.simulation
        if simulation is None:
            self.supervisor.reject(cmd, Refusal.SIMULATION_ONLY, "simulation only", now_s)
            return
        try:
            note = simulation.apply(cmd, motors_enabled=self.supervisor.motors_enabled)
        except ValueError as exc:
            self.supervisor.reject(cmd, Refusal.INVALID_SIMULATION_INPUT, str(exc), now_s)
            return
        if note is not None:
            self.supervisor.emit(EventKind.SIMULATION, note, now_s)

    # ------------------------------------------------------------------ outputs

    def _record(
        self,
        state: ArmState,
        decision: Decision,
        start_s: float,
        lateness_s: float,
        work_s: float,
    ) -> None:
        row = self._batch.next_row()
        cmd = decision.command
        sup = self.supervisor
        row["t_monotonic_s"] = state.t_monotonic_s
        row["t_cycle_start_s"] = start_s
        row["cycle"] = self.cycles
        row["q_rad"] = state.q_rad
        row["qd_rad_per_s"] = state.qd_rad_per_s
        row["tau_nm"] = state.tau_nm
        row["p_m"] = state.p_m
        row["pd_m_per_s"] = state.pd_m_per_s
        row["force_n"] = state.force_n
        row["q_des_rad"] = cmd.q_des_rad
        row["qd_des_rad_per_s"] = cmd.qd_des_rad_per_s
        row["kp_nm_per_rad"] = cmd.kp_nm_per_rad
        row["kd_nms_per_rad"] = cmd.kd_nms_per_rad
        row["tau_ff_nm"] = cmd.tau_ff_nm
        row["mode"] = _MODES.index(self.modes.mode)
        row["action"] = _ACTIONS.index(decision.action)
        row["armed"] = sup.armed
        row["calibrated"] = sup.calibrated
        row["fresh"] = self._reading.fresh
        row["fault_bits"] = sup.fault_bits
        row["limit_bits"] = int(decision.limit_flags)
        row["period_error_s"] = lateness_s
        row["work_s"] = work_s
        exercise = self.modes.exercise
        rc = None if exercise is None else exercise.last
        if rc is None or exercise is None or exercise.returning:
            for name, value in NO_EXERCISE_ROW.items():
                row[name] = value
            if rc is not None:  # the glide back: its spring, but no trial of the patient's
                row["p_ref_m"] = rc.p_ref_m
                row["k_scale"] = rc.k_scale
        else:
            row["p_ref_m"] = rc.p_ref_m
            row["p_cue_m"] = (math.nan, math.nan) if rc.p_cue_m is None else rc.p_cue_m
            row["k_scale"] = rc.k_scale
            row["assisted"] = rc.assisted
            row["trial_index"] = -1 if rc.trial_index is None else rc.trial_index

    def _publish(self, state: ArmState, now_s: float) -> None:
        loop_cfg = self.config.loop
        if now_s >= self._next_blackbox_s or self._batch.full:
            self._next_blackbox_s = now_s + loop_cfg.blackbox_period_s
            if len(self._batch):
                self._out.blackbox(self._batch.flush())
        if now_s >= self._next_snapshot_s:
            self._next_snapshot_s = now_s + loop_cfg.snapshot_period_s
            self._out.snapshot(self.snapshot(state, now_s))

    def stats(self, now_s: float) -> LoopStats:
        """Loop statistics now."""
        n = min(self.cycles, _STATS_WINDOW)
        if n == 0:
            return LoopStats()
        lat = self._lateness[:n] if self.cycles < _STATS_WINDOW else self._lateness
        work = self._work[:n] if self.cycles < _STATS_WINDOW else self._work
        starts = self._starts[:n] if self.cycles < _STATS_WINDOW else self._starts
        span = float(starts.max() - starts.min())
        rate = (n - 1) / span if n > 1 and span > 0 else 0.0
        cpu_now, wall_now = time.process_time(), now_s
        cpu0, wall0 = self._cpu_mark
        if wall_now - wall0 >= 0.5:
            self._cpu_share = (cpu_now - cpu0) / (wall_now - wall0)
            self._cpu_mark = (cpu_now, wall_now)
        p50, p99 = np.percentile(lat, [50.0, 99.0])
        return LoopStats(
            cycles=self.cycles,
            rate_hz=rate,
            overruns=self.overruns,
            skipped=self.skipped,
            period_error_p50_s=float(p50),
            period_error_p99_s=float(p99),
            period_error_max_s=float(lat.max()),
            work_p99_s=float(np.percentile(work, 99.0)),
            cpu_share=self._cpu_share,
            events_dropped=self._out.events_dropped,
            snapshots_dropped=self._out.snapshots_dropped,
            blackbox_dropped=self._out.blackbox_dropped,
        )

    def snapshot(self, state: ArmState, now_s: float) -> StateSnapshot:
        """The current state as a snapshot."""
        sup = self.supervisor
        return StateSnapshot(
            t_monotonic_s=now_s,
            cycle=self.cycles,
            q_rad=state.q_rad,
            qd_rad_per_s=state.qd_rad_per_s,
            tau_nm=state.tau_nm,
            p_m=state.p_m,
            pd_m_per_s=state.pd_m_per_s,
            force_n=state.force_n,
            force_source=state.force_source,
            command=self._last_cmd,
            mode=self.modes.mode,
            ramp_progress=self.modes.ramp_progress,
            armed=sup.armed,
            motors_enabled=sup.motors_enabled,
            calibrated=sup.calibrated,
            lease_held=sup.lease_token is not None,
            latched_faults=tuple(sup.latched),
            limits=sup.limits,
            prescription=self.modes.prescription,
            simulated=self.simulated,
            stats=self.stats(now_s),
            exercise=self._exercise_status(),
            device_estop=sup.device_estop,
        )

    def _exercise_status(self) -> ExerciseStatus | None:
        exercise = self.modes.exercise
        if exercise is None or exercise.last is None or exercise.returning:
            return None
        rc, runner = exercise.last, exercise.runner
        return ExerciseStatus(
            spec=exercise.spec,
            elapsed_s=runner.elapsed_s,
            duration_s=exercise.exercise.t_total_s,
            p_ref_m=rc.p_ref_m,
            p_cue_m=rc.p_cue_m,
            k_scale=rc.k_scale,
            assistance_k_scale=runner.assistance_k_scale,
            mean_k_scale=runner.mean_k_scale,
            assisted=rc.assisted,
            trial_index=rc.trial_index,
            n_trials=len(exercise.exercise.legs),
            trials_ended=exercise.trials_ended,
            trials_succeeded=exercise.trials_succeeded,
            finished=rc.finished,
            virtual_patient=exercise.patient is not None,
        )


def _sleep_until(deadline_s: float, spin_s: float, clock: Callable[[], float]) -> None:
    """Sleep until ``spin_s`` before the deadline, then spin to it."""
    remaining = deadline_s - clock()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while clock() < deadline_s:
        time.sleep(0)  # yield the GIL: the simulator's twin thread may need it to reply


def run_control(
    config: ControlConfig,
    channels: Channels,
    *,
    on_loop: Callable[[ControlLoop], None] | None = None,
    scheduling: str = "in-process (the caller's scheduling)",
    freeze_heap: bool = False,
) -> None:
    """Build the arm and run the loop until ``channels.stop`` is set; then safe state.

    ``on_loop`` receives the loop object before it runs (in-process clients keep it, e.g. to
    reach ``loop.arm``). Errors while opening the device's e-stop input (configured but not
    working: the process must not run without it) or building the arm are reported as a
    STOPPED event, ``channels.failed`` is set, and they are re-raised.
    ``freeze_heap`` (the spawned control process): once built, move every object alive into
    the garbage collector's permanent generation (``gc.freeze``), so a full collection during
    the loop scans only what the loop made since. The loop makes few tracked objects (16 young
    collections and no full one in 20 s at 500 Hz), so this is a guard, not a measured gain:
    a full collection of the ~40 000 objects the start-up leaves takes ~20 ms on the 2-vCPU
    target, ten missed cycles at 500 Hz.
    """
    button: DeviceEStopMonitor | None = None
    if config.device_estop is not None:
        try:
            button = open_device_estop(
                config.device_estop, real_arm=isinstance(config.arm, CanArmConfig)
            )
        except Exception as exc:
            _start_failed(channels, f"cannot start the device e-stop input: {exc}")
            raise
    try:
        arm = make_arm(config.arm, config.geometry)
    except Exception as exc:
        if button is not None:
            button.close()
        _start_failed(channels, f"cannot start the arm: {exc}")
        raise
    loop: ControlLoop | None = None
    try:
        loop = ControlLoop(config, arm, channels, device_estop=button)
        loop.scheduling = scheduling
        if on_loop is not None:
            on_loop(loop)
        if freeze_heap:
            gc.collect()
            gc.freeze()
        channels.ready.set()
        loop.run(channels.stop)
    finally:
        if loop is not None:
            loop.supervisor.emit(
                EventKind.STOPPED, "control loop stopped: safe state", time.monotonic()
            )
            loop.shutdown()
        else:
            arm.safe_state()
            arm.close()
            if button is not None:
                button.close()
        channels.ready.set()


def _start_failed(channels: Channels, why: str) -> None:
    """The control process cannot start: say why (a STOPPED event), then let the client go."""
    _log.exception("%s", why)
    with contextlib.suppress(queue.Full):
        channels.events.put_nowait(Event(0, time.monotonic(), EventKind.STOPPED, why))
    if channels.failed is not None:
        channels.failed.set()
    channels.ready.set()


def stop_when_parent_dies(stop: StopFlag) -> threading.Thread | None:
    """Set ``stop`` when the process that spawned this one ends (even by kill -9).

    The heartbeat watchdog already puts the arm in the safe state when the service goes
    quiet; this also ends the control process, so that it does not keep the CAN bus while a
    restarted service starts another one. Returns the watching thread (None: no parent).
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        return None

    def watch() -> None:
        parent.join()  # returns when the parent's sentinel closes, i.e. when it has ended
        if not stop.is_set():
            _log.error("the service process ended: stopping the control loop (safe state)")
            stop.set()

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread


@dataclass(frozen=True, slots=True)
class Scheduling:
    """What the kernel granted of :class:`LoopConfig`'s scheduling requests.

    Attributes:
        words: what was granted and refused, for people (the start event, the status line).
        refused: the kernel refused at least one request.
    """

    words: str
    refused: bool


def apply_scheduling(loop: LoopConfig) -> Scheduling:
    """Ask the kernel for the control process's CPU affinity and real-time priority
    (:class:`LoopConfig`); returns what was granted (never raises)."""
    notes: list[str] = []
    refused = False
    if loop.cpu_affinity is not None:
        try:
            os.sched_setaffinity(0, set(loop.cpu_affinity))
            notes.append(f"CPUs {sorted(os.sched_getaffinity(0))}")
        except (OSError, ValueError) as exc:
            refused = True
            notes.append(f"CPU affinity {loop.cpu_affinity} refused ({exc})")
    if loop.realtime_priority is None:
        notes.append("normal scheduling")
    else:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop.realtime_priority))
            notes.append(f"real-time priority SCHED_FIFO {loop.realtime_priority}")
        except (OSError, AttributeError) as exc:
            refused = True
            notes.append(
                f"real-time priority refused ({exc}): normal scheduling, deadlines may be "
                "missed under load"
            )
    return Scheduling(", ".join(notes), refused)


def process_main(config: ControlConfig, channels: Channels) -> None:
    """Entry point of the spawned control process.

    It ignores SIGINT: a Ctrl-C in the terminal reaches the whole process group, and the
    service, not the terminal, stops its control process (the stop event, or the service's
    end, :func:`stop_when_parent_dies`), so that the service does not see it end as a crash.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s control %(levelname)s %(message)s"
    )
    for q in (channels.snapshots, channels.blackbox):
        q.cancel_join_thread()  # never hang at exit on a consumer that stopped reading
    stop_when_parent_dies(channels.stop)
    scheduling = apply_scheduling(config.loop)
    if scheduling.refused:
        _log.warning("control process scheduling: %s", scheduling.words)

    def started(_loop: ControlLoop) -> None:
        # Until now the client is waiting for us and reads the events: a failed start's
        # STOPPED event (why) is flushed before the process ends. From now on, never hang.
        channels.events.cancel_join_thread()

    run_control(config, channels, on_loop=started, scheduling=scheduling.words, freeze_heap=True)
