"""The safety supervisor: SAFETY.md rules 1–9, every cycle (layer: backend control process).

Pure logic, no I/O: the loop hands it each cycle's state estimate, the arm's fault values, the
commands that arrived and its own timing; it returns a :class:`Decision` — what to put on the
bus this cycle. It owns arming, the lease, calibration gating, the limits, the watchdogs and the
latched faults.

Rules as implemented:

1. **Safe state** — :meth:`Supervisor._enter_safe` is the one code path, from every fault,
   e-stop, watchdog and DISARM: the controller goes to SAFE at once and the decision is
   ``SAFE_STATE`` (the arm's ``safe_state()``: zero command, exit motor mode) or, with
   ``SafeStateKind.DAMPED``, a Kp 0 / small Kd command every cycle while latched.
2. **No motion at start-up, no automatic resume** — the process starts disarmed with motors
   out of motor mode, polling with zero commands. Only ARM enables them, into HOLD (ramped from
   zero). After a latch: RECOVER (acknowledge) then ARM; commands issued before the latch are
   discarded; prescriptions are never kept across a stop.
3. **Calibration gating** — SET_PRESCRIPTION is refused until CONFIRM_CALIBRATION in this
   process (this power cycle); a motor that stops answering revokes it (it may have lost power).
4. **Limits every cycle** — on the command about to be sent (finite; Kp, Kd within range; the
   torque it renders at the measured state within the torque limit) and, while armed, on the
   state (joint angles inside the virtual walls, endpoint speed, interaction force, measured
   torque). A violation latches a fault and the bad command is never sent. A codec clamp
   reported by the driver is itself a fault (the checks here should have made it impossible).
5. **Ramps** — :mod:`backend.control.controllers`.
6. **Watchdogs** — heartbeat lease (lost while armed: fault; while disarmed: lease released),
   motor freshness (the driver's MISSED_REPLIES after its miss threshold), own overruns
   (N consecutive, a share over a window, or one gap longer than ``max_cycle_gap_s``) while
   the motors are in motor mode (out of it a late cycle renders no torque).
7. **E-stop** — processed before any other command of the cycle, the same cycle's exchange is
   the safe state. The device's own button (``device_estop``, read by the loop at the cycle's
   start: :mod:`backend.control.device_estop`) takes the same path: a new press is an
   ``EStop`` from :data:`~backend.control.messages.DEVICE_ESTOP_SOURCE`; while it stays
   pressed (or unreadable) ARM and RECOVER are refused, so after its release the latch still
   needs the normal acknowledgement.
8. **One controller** — a lease token: the first heartbeat on a free lease takes it; only the
   holder may arm, recover, confirm calibration, set prescriptions or limits.
9. **Faults latch** — with an event (monotonic time, kind, message) until RECOVER.

Every event emitted while a command is handled carries its ``command_id`` (the command's
acknowledgement, or its refusal with a :class:`~backend.control.messages.Refusal`).
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from backend.control.arm import ArmFault, JointCommand
from backend.control.config import ControlConfig, SafeStateKind, SafetyLimits
from backend.control.controllers import ControlMode, ModeManager, Prescription
from backend.control.errors import LimitsError
from backend.control.estimator import ArmState
from backend.control.exercise import (
    GLIDE_IN_MIN_M,
    RETURN_SPEED_M_PER_S,
    ExerciseController,
    glide_controller,
    reference_limits,
    workspace_check,
)
from backend.control.messages import (
    DEVICE_ESTOP_SOURCE,
    REVOKES_CALIBRATION,
    Arm,
    Command,
    CommandId,
    ConfirmCalibration,
    DeviceEStopState,
    Disarm,
    EStop,
    Event,
    EventKind,
    ExercisePhase,
    FaultCode,
    Heartbeat,
    Hold,
    LatchedFault,
    Recover,
    Refusal,
    ReleaseLease,
    SetLimits,
    SetPrescription,
    StartExercise,
    StopExercise,
)
from backend.exercises import ExerciseError, ExerciseRunner
from backend.stiffness import StiffnessTargetError, validate_stiffness
from backend.stiffness.runtime_limits import (
    command_limit_checks,
    force_ok,
    speed_ok,
    state_limit_checks,
)

__all__ = ["Action", "CycleTiming", "Decision", "LimitFlag", "Supervisor"]

#: Faults after which the joints' zero is in doubt: calibration must be re-confirmed.
_REVOKES_CALIBRATION = REVOKES_CALIBRATION

_DEVICE_ESTOP_WORDS = {
    DeviceEStopState.NOT_CONFIGURED: "no e-stop button on the robot is configured",
    DeviceEStopState.RELEASED: "the e-stop button on the robot is released",
    DeviceEStopState.PRESSED: "the e-stop button on the robot is pressed (or its wire is broken)",
    DeviceEStopState.INPUT_FAULT: "the e-stop button on the robot cannot be read: treated as "
    "pressed",
}


class Action(enum.Enum):
    """What the loop does on the bus this cycle."""

    COMMAND = "command"  # arm.cycle(decision.command)
    ENABLE = "enable"  # arm.enable()
    SAFE_STATE = "safe_state"  # arm.safe_state()


class LimitFlag(enum.IntFlag):
    """Per-cycle limit checks that failed (black-box ``limit_bits``)."""

    NONE = 0
    NON_FINITE = 1
    KP = 2
    KD = 4
    TORQUE_COMMAND = 8
    JOINT_WALL = 16
    SPEED = 32
    FORCE = 64
    TORQUE_MEASURED = 128


@dataclass(frozen=True, slots=True)
class Decision:
    """The supervisor's output for one cycle."""

    action: Action
    command: JointCommand
    limit_flags: LimitFlag


@dataclass(frozen=True, slots=True)
class CycleTiming:
    """The loop's own timing for the supervisor's watchdog.

    Attributes:
        overran: this cycle started later than the tolerance after its deadline.
        gap_s: time since the previous cycle's exchange, s (0 on the first cycle).
    """

    overran: bool
    gap_s: float


class _Lease:
    def __init__(self, token: str, now_s: float) -> None:
        self.token = token
        self.renewed_s = now_s


class Supervisor:
    """The control process's safety logic (see the module docstring).

    Args:
        config: the whole control configuration (limits, supervisor, controller).
        modes: the mode manager the supervisor drives.
        simulated: whether the arm is the simulator (auto-confirm of calibration).
        emit: receives every event.
    """

    def __init__(
        self,
        config: ControlConfig,
        modes: ModeManager,
        *,
        simulated: bool,
        emit: Callable[[Event], None],
    ) -> None:
        self._cfg = config
        self._sup = config.supervisor
        self._modes = modes
        self._emit_fn = emit
        self._seq = 0
        self.clinic_limits = config.limits
        self.limits = config.limits
        self.armed = False
        self.motors_enabled = False
        self.calibrated = False
        self.latched: list[LatchedFault] = []
        self._lease: _Lease | None = None
        self._safe_since_s = -math.inf
        self._consecutive_overruns = 0
        self._overrun_window: collections.deque[bool] = collections.deque(
            maxlen=self._sup.overrun_window_cycles
        )
        self._overrun_count = 0
        self._pending_action: Action | None = None
        self._answering: CommandId | None = None
        """The command being handled: the events emitted meanwhile answer it."""
        self._flag_estop_unnamed = False
        """The latched e-stop came from the shared flag; its command (its source) is due."""
        self._simulated = simulated
        self.device_estop = DeviceEStopState.NOT_CONFIGURED
        """The device's e-stop button as of the latest cycle."""
        if self._sup.auto_confirm_calibration:
            if simulated:
                self.calibrated = True
            else:
                raise ValueError("auto_confirm_calibration is for the simulated arm only")

    # ------------------------------------------------------------------ properties

    @property
    def lease_token(self) -> str | None:
        """The token holding the control lease, if any."""
        return None if self._lease is None else self._lease.token

    @property
    def safe(self) -> bool:
        """Not armed (the arm is in, or going to, the safe state)."""
        return not self.armed

    @property
    def fault_bits(self) -> int:
        """Bitmask of the latched fault codes (``FaultCode.bit``)."""
        bits = 0
        for f in self.latched:
            bits |= f.code.bit
        return bits

    # ------------------------------------------------------------------ the cycle

    def step(
        self,
        state: ArmState,
        arm_faults: Sequence[ArmFault],
        commands: Sequence[Command],
        timing: CycleTiming,
        now_s: float,
        *,
        device_estop: DeviceEStopState = DeviceEStopState.NOT_CONFIGURED,
    ) -> Decision:
        """One cycle of supervision; returns what to send. Never raises for bad input.

        ``device_estop`` is the device's e-stop button as the loop read it at this cycle's
        start (NOT_CONFIGURED: there is none).
        """
        self._pending_action = None
        for f in arm_faults:
            code = FaultCode(f.kind.value)
            self._latch(code, f.message, now_s)
        self._watch_loop(timing, now_s)
        commands = self._watch_device_estop(device_estop, commands, now_s)
        self._handle_commands(commands, state, now_s)
        self._watch_heartbeat(now_s)
        flags = LimitFlag.NONE
        if self.armed:
            flags |= self._check_state(state, now_s)
        if self._pending_action is not None:
            return Decision(self._pending_action, JointCommand.zero(), flags)
        if self.armed:
            cmd = self._modes.command(state, now_s)
            exercise = self._modes.exercise
            if exercise is not None and exercise.pending_events:
                for phase, message in exercise.pending_events:
                    self._emit(EventKind.EXERCISE, message, now_s, exercise=phase)
                exercise.pending_events.clear()
            last = None if exercise is None else exercise.last
            if exercise is not None and exercise.returning and last is not None and last.finished:
                # Back at the reference point: hand over to the prescription (same law there).
                self._modes.set_prescription(exercise.prescription, now_s)
                self._emit(
                    EventKind.MODE, "back at the reference point: prescription running", now_s
                )
            bad = self._check_command(cmd, state)
            flags |= bad
            if bad:
                self._latch_command_fault(bad, cmd, now_s)
                if self._pending_action is not None:
                    return Decision(self._pending_action, JointCommand.zero(), flags)
            return Decision(Action.COMMAND, cmd, flags)
        return Decision(Action.COMMAND, self._idle_command(), flags)

    def _idle_command(self) -> JointCommand:
        if self.motors_enabled and self._sup.safe_state is SafeStateKind.DAMPED:
            return JointCommand(kd_nms_per_rad=self._sup.damped_kd_nms_per_rad)
        return JointCommand.zero()

    # ------------------------------------------------------------------ safe state

    def _enter_safe(self, now_s: float, reason: str, *, since_s: float | None = None) -> None:
        """The one code path to the safe state.

        Commands issued before ``since_s`` (default ``now_s``) are discarded from now on.
        """
        was_armed = self.armed
        self.armed = False
        self._end_exercise(f"safe state: {reason}", now_s)
        self._modes.to_safe()
        self._safe_since_s = max(self._safe_since_s, now_s if since_s is None else since_s)
        if self.motors_enabled and self._sup.safe_state is SafeStateKind.LIMP:
            self._pending_action = Action.SAFE_STATE
            self.motors_enabled = False
        if was_armed:
            self._emit(
                EventKind.SAFE_STATE, f"safe state ({self._sup.safe_state}): {reason}", now_s
            )

    def _latch(self, code: FaultCode, message: str, now_s: float) -> None:
        if any(f.code is code for f in self.latched):
            # Already latched and alarmed: one event per fault until it is acknowledged.
            self._enter_safe(now_s, message)
            return
        self.latched.append(LatchedFault(code, now_s, message))
        self._emit(EventKind.FAULT, message, now_s, fault=code)
        if code in _REVOKES_CALIBRATION and self.calibrated:
            self.calibrated = False
            self._emit(
                EventKind.CALIBRATION_REVOKED,
                f"{code}: the motors may have lost power; confirm calibration again",
                now_s,
            )
        self._enter_safe(now_s, message)

    # ------------------------------------------------------------------ watchdogs

    def _watch_loop(self, timing: CycleTiming, now_s: float) -> None:
        sup = self._sup
        if not self.motors_enabled:
            # Out of motor mode a late cycle renders no torque (the motors ignore commands and
            # the loop only polls with zero commands): the watchdog restarts clean at ARM.
            self._consecutive_overruns = 0
            self._overrun_window.clear()
            self._overrun_count = 0
            return
        if len(self._overrun_window) == self._overrun_window.maxlen and self._overrun_window[0]:
            self._overrun_count -= 1
        self._overrun_window.append(timing.overran)
        self._overrun_count += int(timing.overran)
        self._consecutive_overruns = self._consecutive_overruns + 1 if timing.overran else 0
        if timing.gap_s > sup.max_cycle_gap_s:
            self._latch(
                FaultCode.LOOP_OVERRUN,
                f"loop stalled: {timing.gap_s * 1e3:.1f} ms between cycles "
                f"(limit {sup.max_cycle_gap_s * 1e3:.1f} ms)",
                now_s,
            )
        elif self._consecutive_overruns >= sup.max_consecutive_overruns:
            self._latch(
                FaultCode.LOOP_OVERRUN,
                f"{self._consecutive_overruns} consecutive loop overruns",
                now_s,
            )
        elif len(
            self._overrun_window
        ) == self._overrun_window.maxlen and self._overrun_count > sup.overrun_share_max * len(
            self._overrun_window
        ):
            self._latch(
                FaultCode.LOOP_OVERRUN,
                f"{self._overrun_count} overruns in the last {len(self._overrun_window)} cycles",
                now_s,
            )

    def _watch_device_estop(
        self, level: DeviceEStopState, commands: Sequence[Command], now_s: float
    ) -> Sequence[Command]:
        """Record the button's state (an event on every change); a new press (or a line that
        stops answering) joins this cycle's commands as an e-stop, ahead of them."""
        previous = self.device_estop
        self.device_estop = level
        if level is previous:
            return commands
        self._emit(EventKind.DEVICE_ESTOP, _DEVICE_ESTOP_WORDS[level], now_s)
        if not level.asserted or previous.asserted:
            return commands
        why = (
            "pressed, or its wire is broken"
            if level is DeviceEStopState.PRESSED
            else "its input cannot be read"
        )
        stop = EStop(source=f"{DEVICE_ESTOP_SOURCE} ({why})", issued_monotonic_s=now_s)
        return [stop, *commands]

    def _device_estop_refusal(self) -> str | None:
        """Why the button forbids arming or acknowledging now (None: it does not)."""
        if self.device_estop is DeviceEStopState.PRESSED:
            return "the device e-stop is pressed — release it first"
        if self.device_estop is DeviceEStopState.INPUT_FAULT:
            return "the device e-stop cannot be read — check its wiring, then release it"
        return None

    def _watch_heartbeat(self, now_s: float) -> None:
        lease = self._lease
        if lease is None or now_s - lease.renewed_s <= self._sup.heartbeat_timeout_s:
            return
        self._lease = None
        age_ms = (now_s - lease.renewed_s) * 1e3
        if self.armed:
            self._latch(
                FaultCode.HEARTBEAT_LOST,
                f"no heartbeat from the controlling session for {age_ms:.0f} ms",
                now_s,
            )
        self._emit(EventKind.LEASE_RELEASED, f"lease expired after {age_ms:.0f} ms", now_s)

    # ------------------------------------------------------------------ limits

    def _check_state(self, state: ArmState, now_s: float) -> LimitFlag:
        lim = self.limits
        if not state.valid:
            self._latch(FaultCode.NO_STATE, "armed without a reading from both motors", now_s)
            return LimitFlag.NONE
        flags = LimitFlag.NONE
        q = state.q_rad
        for i in (0, 1):
            ok = state_limit_checks(
                q[i],
                state.tau_nm[i],
                q_min_rad=lim.q_min_rad[i],
                q_max_rad=lim.q_max_rad[i],
                tau_max_nm=lim.tau_max_nm[i],
            )
            if not ok.wall_ok:
                flags |= LimitFlag.JOINT_WALL
                self._latch(
                    FaultCode.JOINT_LIMIT,
                    f"joint {i + 1} at {math.degrees(q[i]):.1f}° is outside its virtual walls "
                    f"[{math.degrees(lim.q_min_rad[i]):.1f}°, "
                    f"{math.degrees(lim.q_max_rad[i]):.1f}°]",
                    now_s,
                )
            if not ok.torque_ok:
                flags |= LimitFlag.TORQUE_MEASURED
                self._latch(
                    FaultCode.TORQUE_LIMIT,
                    f"joint {i + 1} measured torque {state.tau_nm[i]:.2f} N·m exceeds "
                    f"{lim.tau_max_nm[i]:.2f} N·m",
                    now_s,
                )
        speed = state.endpoint_speed_m_per_s
        if not speed_ok(speed, speed_max_m_per_s=lim.endpoint_speed_max_m_per_s):
            flags |= LimitFlag.SPEED
            self._latch(
                FaultCode.SPEED_LIMIT,
                f"endpoint speed {speed:.2f} m/s exceeds {lim.endpoint_speed_max_m_per_s:.2f} m/s",
                now_s,
            )
        force = state.force_magnitude_n
        if not force_ok(force, force_max_n=lim.force_max_n):
            flags |= LimitFlag.FORCE
            self._latch(
                FaultCode.FORCE_LIMIT,
                f"interaction force {force:.1f} N exceeds {lim.force_max_n:.1f} N",
                now_s,
            )
        return flags

    def _check_command(self, cmd: JointCommand, state: ArmState) -> LimitFlag:
        if not cmd.is_finite():
            return LimitFlag.NON_FINITE
        lim = self.limits
        flags = LimitFlag.NONE
        tau = cmd.torque_nm(state.q_rad, state.qd_rad_per_s)
        for i in (0, 1):
            ok = command_limit_checks(  # the one check, shared with the mapper's feasibility
                cmd.kp_nm_per_rad[i],
                cmd.kd_nms_per_rad[i],
                cmd.tau_ff_nm[i],
                tau[i],
                tau_max_nm=lim.tau_max_nm[i],
                kp_max_nm_per_rad=lim.kp_max_nm_per_rad[i],
                kd_max_nms_per_rad=lim.kd_max_nms_per_rad[i],
            )
            if not ok.kp_ok:
                flags |= LimitFlag.KP
            if not ok.kd_ok:
                flags |= LimitFlag.KD
            if not ok.torque_ok:
                flags |= LimitFlag.TORQUE_COMMAND
        return flags

    def _latch_command_fault(self, flags: LimitFlag, cmd: JointCommand, now_s: float) -> None:
        if LimitFlag.NON_FINITE in flags:
            self._latch(FaultCode.NON_FINITE_COMMAND, f"non-finite command {cmd}: not sent", now_s)
        elif flags & (LimitFlag.KP | LimitFlag.KD):
            self._latch(FaultCode.GAIN_LIMIT, f"gains outside the limits: {cmd}", now_s)
        else:
            self._latch(FaultCode.TORQUE_LIMIT, f"commanded torque above the limit: {cmd}", now_s)

    # ------------------------------------------------------------------ commands

    def _handle_commands(self, commands: Sequence[Command], state: ArmState, now_s: float) -> None:
        stops = [c for c in commands if isinstance(c, EStop)]
        if stops:
            named = [c for c in stops if not c.from_flag]
            stop = (named or stops)[0]
            self._answering = stop.command_id
            try:
                self._name_flag_estop(stop, now_s)
                fresh = not any(f.code is FaultCode.ESTOP for f in self.latched)
                self._latch(FaultCode.ESTOP, f"e-stop from {stop.source}", now_s)
                if fresh:
                    self._flag_estop_unnamed = stop.from_flag
            finally:
                self._answering = None
            # A lease given back only makes the arm safer: never discarded.
            releases = [c for c in commands if isinstance(c, ReleaseLease)]
            for c in releases:
                self._handle(c, state, now_s)
            others = len(commands) - len(stops) - len(releases)
            if others:
                self._emit(
                    EventKind.COMMANDS_DISCARDED,
                    f"{others} command(s) arriving with the e-stop discarded",
                    now_s,
                )
            return
        discarded = 0
        for cmd in commands:
            issued = cmd.issued_monotonic_s
            stale = (
                not math.isfinite(issued)
                or issued < self._safe_since_s
                or now_s - issued > self._sup.command_max_age_s
            )
            # (a lease given back only makes the arm safer: never discarded)
            if stale and not isinstance(cmd, ReleaseLease):
                discarded += 1
                continue
            self._answering = cmd.command_id
            try:
                self._handle(cmd, state, now_s)
            finally:
                self._answering = None
        if discarded:
            self._emit(
                EventKind.COMMANDS_DISCARDED,
                f"{discarded} command(s) issued before the latest stop, or too old, discarded",
                now_s,
            )

    def _name_flag_estop(self, stop: EStop, now_s: float) -> None:
        """The shared flag stopped the arm before the queued ``EStop`` arrived (its latched
        fault says :data:`ESTOP_FLAG_SOURCE`): now that it has, the fault and one event name
        who pressed it. A later e-stop while latched adds no event."""
        if stop.from_flag or not self._flag_estop_unnamed:
            return
        self._flag_estop_unnamed = False
        for i, f in enumerate(self.latched):
            if f.code is FaultCode.ESTOP:
                message = f"e-stop from {stop.source}"
                self.latched[i] = LatchedFault(f.code, f.t_monotonic_s, message)
                self._emit(
                    EventKind.FAULT,
                    f"{message} (its command came after the shared flag had stopped the arm)",
                    now_s,
                    fault=FaultCode.ESTOP,
                )
                return

    def _reject(self, cmd: Command, refusal: Refusal, reason: str, now_s: float) -> None:
        self._emit(
            EventKind.COMMAND_REJECTED,
            f"{type(cmd).__name__}: {reason}",
            now_s,
            command_id=cmd.command_id,
            refusal=refusal,
        )

    def reject(self, cmd: Command, refusal: Refusal, reason: str, now_s: float) -> None:
        """Refuse ``cmd`` on behalf of the loop (a simulation command it cannot apply)."""
        self._reject(cmd, refusal, reason, now_s)

    def _holds_lease(self, cmd: Command) -> bool:
        return (
            self._lease is not None
            and bool(cmd.session_token)
            and (cmd.session_token == self._lease.token)
        )

    def _handle(self, cmd: Command, state: ArmState, now_s: float) -> None:  # noqa: C901 - flat dispatch over the command types; safety code left as is
        if isinstance(cmd, Heartbeat):
            self._heartbeat(cmd, now_s)
            return
        if isinstance(cmd, ReleaseLease) and not self._holds_lease(cmd):
            return  # already gone (expired, or released): giving it back twice is no error
        if not self._holds_lease(cmd):
            self._reject(
                cmd, Refusal.NO_LEASE, "the session does not hold the control lease", now_s
            )
            return
        if isinstance(cmd, ReleaseLease):
            self._release(cmd, now_s)
        elif isinstance(cmd, Arm):
            self._arm(cmd, state, now_s)
        elif isinstance(cmd, Disarm):
            if self.armed:
                self._enter_safe(now_s, "disarmed by the therapist", since_s=cmd.issued_monotonic_s)
                self._emit(EventKind.DISARMED, "disarmed", now_s)
        elif isinstance(cmd, Hold):
            if not self.armed:
                self._reject(cmd, Refusal.NOT_ARMED, "not armed", now_s)
            else:
                self._end_exercise("the session holds", now_s)
                self._modes.start_hold(state, now_s)
                self._emit(EventKind.MODE, "ramping into HOLD at the current pose", now_s)
        elif isinstance(cmd, SetPrescription):
            if self._exercise_running():
                self._reject(
                    cmd, Refusal.EXERCISE_RUNNING, "an exercise is running: stop it first", now_s
                )
            else:
                self._set_prescription(cmd, state, now_s)
        elif isinstance(cmd, StartExercise):
            self._start_exercise(cmd, now_s)
        elif isinstance(cmd, StopExercise):
            if not self._exercise_running(finished_counts=True):
                self._reject(cmd, Refusal.NO_EXERCISE, "no exercise is running", now_s)
            else:
                self._stop_exercise(state, now_s)
        elif isinstance(cmd, Recover):
            self._recover(cmd, now_s)
        elif isinstance(cmd, ConfirmCalibration):
            off_reference = self._off_calibration_reference(state)
            if self.armed:
                self._reject(
                    cmd,
                    Refusal.CALIBRATION_WHILE_ARMED,
                    "calibration can only be confirmed while disarmed",
                    now_s,
                )
            elif off_reference is not None:
                self._reject(cmd, Refusal.OFF_CALIBRATION_REFERENCE, off_reference, now_s)
            else:
                self.calibrated = True
                self._emit(EventKind.CALIBRATION_CONFIRMED, "calibration confirmed", now_s)
        elif isinstance(cmd, SetLimits):
            self._set_limits(cmd, now_s)
        else:
            self._reject(cmd, Refusal.UNKNOWN_COMMAND, "not a supervisor command", now_s)

    def _off_calibration_reference(self, state: ArmState) -> str | None:
        """Why the arm is not at its homing reference (None: it is, or there is no check)."""
        ref = self._sup.calibration_reference_rad
        if ref is None:
            return None
        tol = self._sup.calibration_tolerance_rad
        for i in (0, 1):
            q = float(state.q_rad[i])
            if not (math.isfinite(q) and abs(q - ref[i]) <= tol):
                return (
                    f"calibration refused: joint {i + 1} reads {math.degrees(q):.1f} deg, more "
                    f"than {math.degrees(tol):.1f} deg from its reference "
                    f"{math.degrees(ref[i]):.1f} deg; bring the arm to the reference pose"
                )
        return None

    def _heartbeat(self, cmd: Heartbeat, now_s: float) -> None:
        if not cmd.session_token:
            self._reject(cmd, Refusal.NO_TOKEN, "a heartbeat needs a session token", now_s)
        elif self._lease is None:
            self._lease = _Lease(cmd.session_token, now_s)
            self._emit(EventKind.LEASE_ACQUIRED, "control lease acquired", now_s)
        elif self._lease.token == cmd.session_token:
            self._lease.renewed_s = now_s
        else:
            self._reject(cmd, Refusal.LEASE_TAKEN, "another session holds the control lease", now_s)

    def _release(self, cmd: ReleaseLease, now_s: float) -> None:
        """The holder gives the lease back: safe first if armed; calibration and latched
        faults stay (they belong to the arm, not to the session)."""
        if self.armed:
            self._enter_safe(
                now_s, "the session released the robot", since_s=cmd.issued_monotonic_s
            )
            self._emit(EventKind.DISARMED, "disarmed", now_s)
        self._lease = None
        self._emit(EventKind.LEASE_RELEASED, "lease released by the session", now_s)

    def _arm(self, cmd: Arm, state: ArmState, now_s: float) -> None:
        refusal: tuple[Refusal, str] | None = None
        pressed = self._device_estop_refusal()
        if pressed is not None:
            refusal = (Refusal.DEVICE_ESTOP_PRESSED, pressed)
        elif self.latched:
            refusal = (
                Refusal.FAULTS_LATCHED,
                "faults are latched: acknowledge (RECOVER) first",
            )
        elif self.armed:
            refusal = (Refusal.ALREADY_ARMED, "already armed")
        elif not state.valid or not state.fresh:
            refusal = (Refusal.NO_FRESH_READING, "no fresh reading from both motors")
        elif not all(
            lo <= q <= hi
            for lo, q, hi in zip(
                self.limits.q_min_rad, state.q_rad, self.limits.q_max_rad, strict=True
            )
        ):
            refusal = (Refusal.OUTSIDE_WALLS, "the arm is outside its virtual walls")
        elif moving := [  # (a NaN speed is refused too)
            abs(v) for v in state.qd_rad_per_s if not abs(v) <= self._sup.arm_max_speed_rad_s
        ]:
            refusal = (
                Refusal.ARM_MOVING,
                f"the arm is moving ({math.degrees(moving[0]):.0f} deg/s, at most "
                f"{math.degrees(self._sup.arm_max_speed_rad_s):.0f} deg/s to arm)",
            )
        if refusal is not None:
            self._reject(cmd, *refusal, now_s)
            return
        self.armed = True
        self.motors_enabled = True
        self._pending_action = Action.ENABLE
        self._modes.start_hold(state, now_s)
        self._emit(EventKind.ARMED, "armed: motors enabled, ramping into HOLD", now_s)

    def _recover(self, cmd: Recover, now_s: float) -> None:
        pressed = self._device_estop_refusal()
        if pressed is not None:
            self._reject(cmd, Refusal.DEVICE_ESTOP_PRESSED, pressed, now_s)
            return
        if not self.latched:
            return
        codes = ", ".join(str(f.code) for f in self.latched)
        self.latched.clear()
        self._flag_estop_unnamed = False
        self._consecutive_overruns = 0
        self._overrun_window.clear()
        self._overrun_count = 0
        if self.motors_enabled:  # the DAMPED safe state: now go limp and leave motor mode
            self.motors_enabled = False
            self._pending_action = Action.SAFE_STATE
        self._emit(EventKind.FAULTS_ACKNOWLEDGED, f"acknowledged: {codes}", now_s)

    def _set_prescription(self, cmd: SetPrescription, state: ArmState, now_s: float) -> None:
        p = cmd.prescription
        if not self.armed:
            self._reject(cmd, Refusal.NOT_ARMED, "not armed", now_s)
            return
        if not self.calibrated:
            self._reject(
                cmd,
                Refusal.NOT_CALIBRATED,
                "calibration is not confirmed for this power cycle",
                now_s,
            )
            return
        problem = prescription_problem(p, self.limits)
        if problem is not None:
            self._reject(cmd, Refusal.INVALID_PRESCRIPTION, problem, now_s)
            return
        try:
            glide = glide_controller(
                self._cfg.geometry, p, self.limits, state.p_m, done_m=GLIDE_IN_MIN_M
            )
        except ExerciseError as exc:
            self._reject(
                cmd,
                Refusal.UNREACHABLE_REFERENCE,
                f"the reference point is far from the hand and the straight way there leaves "
                f"the workspace ({exc}): bring the arm nearer the reference pose first",
                now_s,
            )
            return
        if glide is None:
            self._modes.set_prescription(p, now_s)
        else:
            self._modes.start_exercise(glide, now_s)
            self._emit(
                EventKind.MODE,
                f"gliding to the prescription's reference point at "
                f"{RETURN_SPEED_M_PER_S * 100:.0f} cm/s",
                now_s,
            )
        self._emit(
            EventKind.PRESCRIPTION,
            f"{p.method} prescription: joint stiffness {p.kp_nm_per_rad[0]:.1f} / "
            f"{p.kp_nm_per_rad[1]:.1f} N·m/rad, damping {p.kd_nms_per_rad[0]:.2f} / "
            f"{p.kd_nms_per_rad[1]:.2f} N·m·s/rad, reference pose θ1 "
            f"{math.degrees(p.q0_rad[0]):.1f}°, θ2 {math.degrees(p.q0_rad[1]):.1f}°",
            now_s,
        )

    def _start_exercise(self, cmd: StartExercise, now_s: float) -> None:
        p = self._modes.prescription
        no_stiffness = (Refusal.NO_STIFFNESS, "no stiffness prescription is running")
        refusal: tuple[Refusal, str] | None = None
        if not self.armed:
            refusal = (Refusal.NOT_ARMED, "not armed")
        elif not self.calibrated:
            refusal = (Refusal.NOT_CALIBRATED, "calibration is not confirmed for this power cycle")
        elif self._exercise_running():
            refusal = (Refusal.EXERCISE_RUNNING, "an exercise is already running: stop it first")
        elif p is None or self._modes.mode not in (
            ControlMode.STIFFNESS_KP,
            ControlMode.STIFFNESS_HYBRID,
        ):
            refusal = no_stiffness
        elif cmd.virtual_patient is not None and not self._simulated:
            refusal = (Refusal.SIMULATION_ONLY, "a virtual patient exists only in simulation")
        if refusal is not None or p is None:
            self._reject(cmd, *(refusal or no_stiffness), now_s)
            return
        spec = cmd.spec
        try:
            exercise = spec.build(workspace_check(self._cfg.geometry, self.limits, p.q0_rad))
            runner = ExerciseRunner(
                exercise, spec.prescription(), limits=reference_limits(self.limits)
            )
        except (ExerciseError, ValueError) as exc:
            self._reject(cmd, Refusal.INVALID_EXERCISE, str(exc), now_s)
            return
        if self._modes.exercise is not None:  # a finished one, or the glide back
            self._end_exercise("replaced by a new exercise", now_s)
        controller = ExerciseController(
            self._cfg.geometry,
            p,
            spec,
            exercise,
            runner,
            virtual_patient=cmd.virtual_patient,
        )
        self._modes.start_exercise(controller, now_s)
        who = ", virtual patient" if cmd.virtual_patient is not None else ""
        self._emit(
            EventKind.EXERCISE,
            f"exercise started: {spec.kind}, {spec.mode}, {len(exercise.legs)} trials, "
            f"{exercise.t_total_s:.1f} s{who}",
            now_s,
            exercise=ExercisePhase.STARTED,
        )

    def _exercise_running(self, *, finished_counts: bool = False) -> bool:
        """An exercise of the patient's is running (not the glide back; a finished one only
        with ``finished_counts``: it still holds the reference at its last target)."""
        exercise = self._modes.exercise
        if exercise is None or exercise.returning:
            return False
        finished = exercise.last is not None and exercise.last.finished
        return finished_counts or not finished

    def _stop_exercise(self, state: ArmState, now_s: float) -> None:
        """End the exercise and glide back to the prescription's reference point."""
        exercise = self._modes.exercise
        if exercise is None:  # the caller checked
            raise RuntimeError("no exercise to stop")
        self._end_exercise("stopped by the therapist", now_s)
        try:
            glide = glide_controller(
                self._cfg.geometry, exercise.prescription, self.limits, state.p_m
            )
        except ExerciseError as exc:
            self._modes.start_hold(state, now_s)
            self._emit(
                EventKind.MODE,
                f"no straight way back to the reference point ({exc}): ramping into HOLD here",
                now_s,
            )
            return
        if glide is None:
            self._modes.set_prescription(exercise.prescription, now_s)
            self._emit(EventKind.MODE, "at the reference point: prescription running", now_s)
            return
        self._modes.start_exercise(glide, now_s)
        self._emit(
            EventKind.MODE,
            f"returning to the reference point at {RETURN_SPEED_M_PER_S * 100:.0f} cm/s",
            now_s,
        )

    def _end_exercise(self, reason: str, now_s: float) -> None:
        """Log the end of a running exercise (the caller changes the mode)."""
        exercise = self._modes.exercise
        if exercise is None or exercise.returning:
            return
        for phase, message in exercise.pending_events:
            self._emit(EventKind.EXERCISE, message, now_s, exercise=phase)
        exercise.pending_events.clear()
        runner = exercise.runner
        self._emit(
            EventKind.EXERCISE,
            f"exercise stopped: {reason}; {exercise.trials_ended} trial(s) ended, "
            f"{exercise.trials_succeeded} succeeded, mean k_scale {runner.mean_k_scale:.2f}",
            now_s,
            exercise=ExercisePhase.STOPPED,
        )

    def _set_limits(self, cmd: SetLimits, now_s: float) -> None:
        if self._exercise_running(finished_counts=True):
            self._reject(
                cmd, Refusal.EXERCISE_RUNNING, "an exercise is running: stop it first", now_s
            )
            return
        try:
            new = self.clinic_limits.tightened(cmd.limits)
        except (LimitsError, ValueError) as exc:
            self._reject(cmd, Refusal.INVALID_LIMITS, str(exc), now_s)
            return
        active = self._modes.prescription
        if self.armed and active is not None:
            problem = prescription_problem(active, new)
            if problem is not None:
                self._reject(
                    cmd,
                    Refusal.LIMITS_VIOLATE_PRESCRIPTION,
                    f"the active prescription would violate them: {problem}",
                    now_s,
                )
                return
        self.limits = new
        self._emit(EventKind.LIMITS, f"patient limits applied: {_limits_text(new)}", now_s)

    # ------------------------------------------------------------------ events

    def _emit(
        self,
        kind: EventKind,
        message: str,
        now_s: float,
        *,
        fault: FaultCode | None = None,
        command_id: CommandId | None = None,
        refusal: Refusal | None = None,
        exercise: ExercisePhase | None = None,
    ) -> None:
        self._seq += 1
        answers = self._answering if command_id is None else command_id
        self._emit_fn(Event(self._seq, now_s, kind, message, fault, answers, refusal, exercise))

    def emit(self, kind: EventKind, message: str, now_s: float) -> None:
        """Emit an event on behalf of the loop (same sequence numbers)."""
        self._emit(kind, message, now_s)

    def latch_internal(self, message: str, now_s: float) -> None:
        """Latch an INTERNAL_ERROR (the loop caught an unexpected exception)."""
        self._latch(FaultCode.INTERNAL_ERROR, message, now_s)


def prescription_problem(p: Prescription, limits: SafetyLimits) -> str | None:
    """Why a prescription may not run under ``limits``, or ``None`` if it may."""
    if not all(math.isfinite(x) for x in p.values()):
        return "non-finite value in the prescription"
    if p.mode not in (ControlMode.STIFFNESS_KP, ControlMode.STIFFNESS_HYBRID):
        return f"unknown method {p.method!r}"
    try:
        validate_stiffness(np.asarray(p.k_n_per_m, dtype=np.float64))
    except StiffnessTargetError as exc:
        return str(exc)
    for i in (0, 1):
        if not 0.0 <= p.kp_nm_per_rad[i] <= limits.kp_max_nm_per_rad[i]:
            bound = limits.kp_max_nm_per_rad[i]
            return f"Kp of joint {i + 1} = {p.kp_nm_per_rad[i]} outside [0, {bound}] N·m/rad"
        if not 0.0 <= p.kd_nms_per_rad[i] <= limits.kd_max_nms_per_rad[i]:
            bound = limits.kd_max_nms_per_rad[i]
            return f"Kd of joint {i + 1} = {p.kd_nms_per_rad[i]} outside [0, {bound}] N·m·s/rad"
        if not limits.q_min_rad[i] <= p.q0_rad[i] <= limits.q_max_rad[i]:
            return f"q0 of joint {i + 1} lies outside the virtual walls"
    return None


def _limits_text(lim: SafetyLimits) -> str:
    """``lim`` in words for the event list (degrees and units, rounded for people)."""

    def pair(v: tuple[float, float], digits: int) -> str:
        return f"{v[0]:.{digits}f} / {v[1]:.{digits}f}"

    walls = " and ".join(
        f"θ{i + 1} {math.degrees(lim.q_min_rad[i]):.0f}° to {math.degrees(lim.q_max_rad[i]):.0f}°"
        for i in (0, 1)
    )
    return (
        f"torque up to {pair(lim.tau_max_nm, 1)} N·m, joint stiffness up to "
        f"{pair(lim.kp_max_nm_per_rad, 0)} N·m/rad, damping up to "
        f"{pair(lim.kd_max_nms_per_rad, 2)} N·m·s/rad, walls {walls}, hand speed up to "
        f"{lim.endpoint_speed_max_m_per_s:.2f} m/s, force up to {lim.force_max_n:.0f} N"
    )
