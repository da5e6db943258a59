"""Typed messages between the service and the control process (layer: backend control process).

Small frozen dataclasses, pickled over multiprocessing queues (see :mod:`backend.control.ipc`).

Commands **in** (:data:`Command`): every command carries ``session_token`` (the lease of the
controlling therapist session, SAFETY.md rule 8), ``issued_monotonic_s`` (``time.monotonic``
when it was built; CLOCK_MONOTONIC is shared by all processes of one machine) and
``command_id`` (unique; every event that answers the command carries it, see below). The control
process discards a command issued before its latest entry into the safe state (commands queued
before a stop never act after it) or older than ``SupervisorConfig.command_max_age_s``.
:class:`EStop` is accepted from anyone, with or without a token. The simulation-only commands
(:class:`SetExternalForce`, :class:`PinEndpoint`, :class:`InjectFault`) are refused on the real
arm.

Out: :class:`StateSnapshot` (latest value, ~50 Hz), :class:`Event` (every safety-relevant
change, in order), and black-box batches (numpy structured arrays, see
:mod:`backend.control.blackbox`).

Correlation: an event caused by a command (its acknowledgement — ARMED, MODE, PRESCRIPTION,
an EXERCISE start, … — or its refusal, COMMAND_REJECTED) carries that command's
``command_id``; a refusal carries a :class:`Refusal` and an EXERCISE event an
:class:`ExercisePhase`. Messages are for people: code matches ids and enums, never the text.
"""

from __future__ import annotations

import enum
import secrets
import time
from dataclasses import dataclass, field

from backend.control.arm import ArmFaultKind, JointCommand
from backend.control.config import Pair, PatientLimits, SafetyLimits
from backend.control.controllers import ControlMode, Prescription
from backend.control.estimator import ForceSource
from backend.exercises import ExerciseKind, ExerciseMode, ExerciseSpec, VirtualPatientParams

__all__ = [
    "REVOKES_CALIBRATION",
    "Arm",
    "Command",
    "CommandId",
    "ConfirmCalibration",
    "DeviceEStopState",
    "Disarm",
    "EStop",
    "Event",
    "EventKind",
    "ExercisePhase",
    "ExerciseStatus",
    "FaultCode",
    "Heartbeat",
    "Hold",
    "InjectFault",
    "LatchedFault",
    "LoopStats",
    "PinEndpoint",
    "Recover",
    "Refusal",
    "SetExternalForce",
    "SetLimits",
    "SetPrescription",
    "StartExercise",
    "StateSnapshot",
    "StopExercise",
]


# ------------------------------------------------------------------------------ commands in


CommandId = str
"""A command's id: unique among the commands of every process (64 random bits, hex)."""


def new_command_id() -> CommandId:
    """A fresh command id."""
    return secrets.token_hex(8)


@dataclass(frozen=True, slots=True, kw_only=True)
class _CommandBase:
    session_token: str = ""
    issued_monotonic_s: float = field(default_factory=time.monotonic)
    command_id: CommandId = field(default_factory=new_command_id)


@dataclass(frozen=True, slots=True, kw_only=True)
class Heartbeat(_CommandBase):
    """Renew (or acquire, when free) the control lease of ``session_token``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ReleaseLease(_CommandBase):
    """Give the control lease of ``session_token`` back at once (the session ended or was
    aborted), so the next session can take it without waiting for the watchdog. Disarms
    first when armed; calibration and latched faults are kept."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Arm(_CommandBase):
    """Enable the motors and HOLD the current pose (ramped from zero). Needs the lease, no
    latched fault, a valid reading and a pose inside the virtual walls."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Disarm(_CommandBase):
    """Go to the safe state (no fault latched)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Hold(_CommandBase):
    """Leave the stiffness mode: ramp (from zero) into HOLD at the current pose."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SetPrescription(_CommandBase):
    """Run a mapped prescription (ramped). Needs the lease, ARMED and a confirmed calibration."""

    prescription: Prescription


@dataclass(frozen=True, slots=True, kw_only=True)
class StartExercise(_CommandBase):
    """Run an exercise on the active stiffness prescription: the spring's reference point moves
    (and, assist-as-needed, its stiffness scales 0..1) as the exercise runner commands, through
    the same limits and ramps. Needs the lease, ARMED and a stiffness mode.

    Attributes:
        spec: the exercise (built again here; refused with an event when it cannot run).
        virtual_patient: simulation only: a virtual patient performs the exercise (its hand
            force drives the plant); None: the real (or dragged) hand.
    """

    spec: ExerciseSpec
    virtual_patient: VirtualPatientParams | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class StopExercise(_CommandBase):
    """End the running exercise: ramp (from zero) into HOLD where the arm is (never a pull
    back to the prescription's reference pose). Needs the lease."""


@dataclass(frozen=True, slots=True, kw_only=True)
class EStop(_CommandBase):
    """Software e-stop: safe state within one cycle, latched until RECOVER. From anyone."""

    source: str = "unknown"

    @property
    def from_flag(self) -> bool:
        """Made by the loop from the shared flag alone (its queued command, which names the
        source, has not arrived yet)."""
        return self.source == ESTOP_FLAG_SOURCE


DEVICE_ESTOP_SOURCE = "the e-stop button on the robot"
"""The source of the e-stop the device's own button makes (``DeviceEStopConfig``)."""

ESTOP_GATE_SOURCE = "the e-stop gate (a dashboard page's e-stop)"
"""The source of the e-stop the loop makes when the e-stop gate (:mod:`backend.gate`) set the
shared flag: no command follows (the page's e-stop through the service's route, which it sends
at the same time, names the user in the session's events and the audit log)."""
ESTOP_FLAG_SOURCE = "a client (its command still queued)"
"""The source of the e-stop the loop makes from the shared flag alone, when the queued
``EStop`` (with its real source) has not arrived yet; the supervisor names the real source
when it comes."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Recover(_CommandBase):
    """Acknowledge every latched fault (the arm stays disarmed; ARM again to move)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ConfirmCalibration(_CommandBase):
    """The joint zero/homing is confirmed for this power cycle (only while disarmed)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SetLimits(_CommandBase):
    """Per-patient limits; they may only tighten the clinic's (else rejected)."""

    limits: PatientLimits


@dataclass(frozen=True, slots=True, kw_only=True)
class SetExternalForce(_CommandBase):
    """Simulation only: the virtual patient's hand, a force on the endpoint (base frame, on the
    arm), N."""

    f_on_arm_n: Pair


@dataclass(frozen=True, slots=True, kw_only=True)
class PinEndpoint(_CommandBase):
    """Simulation only: hold the endpoint on the rig's stiff pin at ``p_m`` (m); None releases."""

    p_m: Pair | None


@dataclass(frozen=True, slots=True, kw_only=True)
class InjectFault(_CommandBase):
    """Simulation/test hook (needs ``SimArmConfig.test_hooks``): inject faults.

    Attributes:
        joint: the joint whose motor twin is changed (0 or 1), or None.
        silent / drop_next / error_code / temperature_c: ``FaultInjection`` fields of the twin.
        transmit_failure: make every send fail (ENOBUFS) or work again.
        loop_delay_s: stall the next cycle this long (an artificial overrun), s.
        clear: clear every injected fault first.
        reset_pose_rad: put the plant at rest at these joint angles (only while disarmed).
    """

    joint: int | None = None
    silent: bool | None = None
    drop_next: int | None = None
    error_code: int | None = None
    temperature_c: float | None = None
    transmit_failure: bool | None = None
    loop_delay_s: float = 0.0
    clear: bool = False
    reset_pose_rad: Pair | None = None


Command = (
    Heartbeat
    | ReleaseLease
    | Arm
    | Disarm
    | Hold
    | SetPrescription
    | StartExercise
    | StopExercise
    | EStop
    | Recover
    | ConfirmCalibration
    | SetLimits
    | SetExternalForce
    | PinEndpoint
    | InjectFault
)
"""Every command the control process accepts."""


# ------------------------------------------------------------------------------ out


class FaultCode(enum.StrEnum):
    """Latched faults: the supervisor's own plus every :class:`ArmFaultKind`."""

    ESTOP = "estop"
    HEARTBEAT_LOST = "heartbeat_lost"
    LOOP_OVERRUN = "loop_overrun"
    NON_FINITE_COMMAND = "non_finite_command"
    GAIN_LIMIT = "gain_limit"
    TORQUE_LIMIT = "torque_limit"
    JOINT_LIMIT = "joint_limit"
    SPEED_LIMIT = "speed_limit"
    FORCE_LIMIT = "force_limit"
    NO_STATE = "no_state"
    INTERNAL_ERROR = "internal_error"
    MISSED_REPLIES = ArmFaultKind.MISSED_REPLIES.value
    MOTOR_ERROR = ArmFaultKind.MOTOR_ERROR.value
    OVER_TEMPERATURE = ArmFaultKind.OVER_TEMPERATURE.value
    TRANSMIT_FAILURE = ArmFaultKind.TRANSMIT_FAILURE.value
    RECEIVE_FAILURE = ArmFaultKind.RECEIVE_FAILURE.value
    ERROR_FRAME = ArmFaultKind.ERROR_FRAME.value
    BUS_OFF = ArmFaultKind.BUS_OFF.value
    DECODE_ERROR = ArmFaultKind.DECODE_ERROR.value
    INVALID_COMMAND = ArmFaultKind.INVALID_COMMAND.value
    CODEC_CLAMP = ArmFaultKind.CODEC_CLAMP.value
    ENABLE_FAILED = ArmFaultKind.ENABLE_FAILED.value
    SIMULATOR_ERROR = ArmFaultKind.SIMULATOR_ERROR.value
    CONTROL_PROCESS_LOST = "control_process_lost"
    """Latched by the service, never by the control process: the previous control process
    ended unexpectedly and this one replaced it (``backend.app.control_watch``)."""

    @property
    def bit(self) -> int:
        """This code's bit in the black box's ``fault_bits``."""
        return 1 << list(FaultCode).index(self)


REVOKES_CALIBRATION = frozenset(
    {
        FaultCode.MISSED_REPLIES,
        FaultCode.BUS_OFF,
        FaultCode.ENABLE_FAILED,
        FaultCode.MOTOR_ERROR,
        FaultCode.DECODE_ERROR,
    }
)
"""Faults after which the joints' zero can no longer be trusted, so calibration must be
confirmed again: a motor that may have reset or lost power (missed replies, bus off, a
failed enable), one that reported an error (encoder fault, under-voltage, …), or a position
reply that could not be decoded. The supervisor revokes calibration on these; a stopped
session then calibrates again before it arms (backend.app.sessions.state)."""


@dataclass(frozen=True, slots=True)
class LatchedFault:
    """A fault that holds the arm safe until acknowledged (RECOVER).

    Attributes:
        code: what.
        t_monotonic_s: when it latched, ``time.monotonic``, s.
        message: detail for the alarm.
    """

    code: FaultCode
    t_monotonic_s: float
    message: str


class EventKind(enum.StrEnum):
    """Kinds of events in the event log."""

    STARTED = "started"
    STOPPED = "stopped"
    FAULT = "fault"
    FAULTS_ACKNOWLEDGED = "faults_acknowledged"
    SAFE_STATE = "safe_state"
    ARMED = "armed"
    DISARMED = "disarmed"
    MODE = "mode"
    PRESCRIPTION = "prescription"
    LIMITS = "limits"
    CALIBRATION_CONFIRMED = "calibration_confirmed"
    CALIBRATION_REVOKED = "calibration_revoked"
    LEASE_ACQUIRED = "lease_acquired"
    LEASE_RELEASED = "lease_released"
    COMMAND_REJECTED = "command_rejected"
    COMMANDS_DISCARDED = "commands_discarded"
    SIMULATION = "simulation"
    EXERCISE = "exercise"
    DEVICE_ESTOP = "device_estop"
    """The device's e-stop button changed: pressed (or its wire broke), released, unreadable."""


class DeviceEStopState(enum.StrEnum):
    """The device's own e-stop button (a normally-closed contact on a GPIO line), as the
    control process reads it each cycle."""

    NOT_CONFIGURED = "not_configured"
    """No device e-stop in the commissioning file (the simulator)."""
    RELEASED = "released"
    """The circuit is closed (and has stayed closed for the debounce time)."""
    PRESSED = "pressed"
    """The circuit is open: the button is pressed or a wire is broken (one contact cannot
    tell them apart)."""
    INPUT_FAULT = "input_fault"
    """The line cannot be read: treated as pressed."""

    @property
    def asserted(self) -> bool:
        """The arm must stop and may not be armed."""
        return self in (DeviceEStopState.PRESSED, DeviceEStopState.INPUT_FAULT)


class Refusal(enum.StrEnum):
    """Why the control process refused a command (a COMMAND_REJECTED event's ``refusal``)."""

    NO_LEASE = "no_lease"
    """The command's session does not hold the control lease."""
    LEASE_TAKEN = "lease_taken"
    """A heartbeat for a lease another session holds."""
    NO_TOKEN = "no_token"
    """A heartbeat without a session token."""
    NOT_ARMED = "not_armed"
    ALREADY_ARMED = "already_armed"
    FAULTS_LATCHED = "faults_latched"
    NO_FRESH_READING = "no_fresh_reading"
    OUTSIDE_WALLS = "outside_walls"
    ARM_MOVING = "arm_moving"
    """Arming while a joint moves faster than the configured speed."""
    NOT_CALIBRATED = "not_calibrated"
    """Calibration is not confirmed for this power cycle."""
    CALIBRATION_WHILE_ARMED = "calibration_while_armed"
    OFF_CALIBRATION_REFERENCE = "off_calibration_reference"
    EXERCISE_RUNNING = "exercise_running"
    NO_EXERCISE = "no_exercise"
    NO_STIFFNESS = "no_stiffness"
    """An exercise needs a running stiffness prescription."""
    SIMULATION_ONLY = "simulation_only"
    INVALID_EXERCISE = "invalid_exercise"
    INVALID_PRESCRIPTION = "invalid_prescription"
    UNREACHABLE_REFERENCE = "unreachable_reference"
    """The straight way to the prescription's reference point leaves the workspace."""
    INVALID_LIMITS = "invalid_limits"
    LIMITS_VIOLATE_PRESCRIPTION = "limits_violate_prescription"
    INVALID_SIMULATION_INPUT = "invalid_simulation_input"
    DEVICE_ESTOP_PRESSED = "device_estop_pressed"
    """The device's e-stop button is pressed (or its wire is broken): no arming, no
    acknowledging until it is released."""
    UNKNOWN_COMMAND = "unknown_command"


class ExercisePhase(enum.StrEnum):
    """What an EXERCISE event reports (its ``exercise``)."""

    STARTED = "started"
    TARGET = "target"
    TRIAL_ENDED = "trial_ended"
    ASSISTANCE_ADAPTED = "assistance_adapted"
    FINISHED = "finished"
    """All trials done: the reference holds at the last target."""
    STOPPED = "stopped"
    """Ended before it finished (the therapist, the session, the safe state), or a finished
    one replaced."""

    @property
    def ends(self) -> bool:
        """The exercise is over (finished or stopped)."""
        return self in (ExercisePhase.FINISHED, ExercisePhase.STOPPED)


@dataclass(frozen=True, slots=True)
class Event:
    """One entry of the event log.

    Attributes:
        seq: running number in this process (gaps mean events were dropped).
        t_monotonic_s: when, ``time.monotonic``, s.
        kind: what kind.
        message: human-readable detail (for people; code matches the typed fields).
        fault: the fault code for FAULT events.
        command_id: the command this event answers (its acknowledgement or refusal), or None.
        refusal: why, for COMMAND_REJECTED events.
        exercise: what happened, for EXERCISE events.
    """

    seq: int
    t_monotonic_s: float
    kind: EventKind
    message: str
    fault: FaultCode | None = None
    command_id: CommandId | None = None
    refusal: Refusal | None = None
    exercise: ExercisePhase | None = None


@dataclass(frozen=True, slots=True)
class LoopStats:
    """Loop statistics (since start, and over the recent window of cycles).

    Attributes:
        cycles: cycles run. rate_hz: achieved rate over the recent window.
        overruns: cycles that started later than the tolerance. skipped: deadlines skipped.
        period_error_p50_s / p99_s / max_s: |actual − nominal| start-time error, recent window.
        work_p99_s: compute + bus time of a cycle, 99th percentile, recent window.
        cpu_share: process CPU time / wall time over the recent window (1.0 = one core).
        events_dropped / snapshots_dropped / blackbox_dropped: messages a slow consumer lost.
    """

    cycles: int = 0
    rate_hz: float = 0.0
    overruns: int = 0
    skipped: int = 0
    period_error_p50_s: float = 0.0
    period_error_p99_s: float = 0.0
    period_error_max_s: float = 0.0
    work_p99_s: float = 0.0
    cpu_share: float = 0.0
    events_dropped: int = 0
    snapshots_dropped: int = 0
    blackbox_dropped: int = 0


@dataclass(frozen=True, slots=True)
class ExerciseStatus:
    """The running exercise, as of the latest cycle (base frame, SI).

    Attributes:
        spec: what is running.
        elapsed_s: time since it started, s. duration_s: its nominal length, s.
        p_ref_m: the spring's reference point now, m.
        p_cue_m: what the patient is shown (target, or the moving point of a traced path).
        k_scale: the stiffness scale commanded now (0..1 of the prescription).
        assistance_k_scale: the assist-as-needed level (the ramp's target), 0..1.
        mean_k_scale: time-mean of the commanded scale so far.
        assisted: the reference is leading the patient now.
        trial_index: the current trial (0-based), None between trials.
        n_trials / trials_ended / trials_succeeded: progress through the trials.
        finished: all trials done (the reference holds at the last target).
        virtual_patient: a simulated patient performs it.
    """

    spec: ExerciseSpec
    elapsed_s: float
    duration_s: float
    p_ref_m: Pair
    p_cue_m: Pair | None
    k_scale: float
    assistance_k_scale: float
    mean_k_scale: float
    assisted: bool
    trial_index: int | None
    n_trials: int
    trials_ended: int
    trials_succeeded: int
    finished: bool
    virtual_patient: bool

    @property
    def kind(self) -> ExerciseKind:
        return self.spec.kind

    @property
    def mode(self) -> ExerciseMode:
        return self.spec.mode


@dataclass(frozen=True, slots=True)
class StateSnapshot:
    """The latest state of the control process (for the UI; never in the safety path).

    Angles in radians (convert to degrees at the UI edge only).
    """

    t_monotonic_s: float
    cycle: int
    q_rad: Pair
    qd_rad_per_s: Pair
    tau_nm: Pair
    p_m: Pair
    pd_m_per_s: Pair
    force_n: Pair
    force_source: ForceSource
    command: JointCommand
    mode: ControlMode
    ramp_progress: float
    armed: bool
    motors_enabled: bool
    calibrated: bool
    lease_held: bool
    latched_faults: tuple[LatchedFault, ...]
    limits: SafetyLimits
    prescription: Prescription | None
    simulated: bool
    stats: LoopStats
    exercise: ExerciseStatus | None = None
    device_estop: DeviceEStopState = DeviceEStopState.NOT_CONFIGURED
