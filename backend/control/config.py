"""Typed configuration of the control process (layer: backend control process).

Values only: the application's start-up builds them (from settings or a CLI) and passes them
down; nothing here reads files or environment variables.

Safe state (SAFETY.md rule 1), selected by :class:`SafeStateKind`:

- ``LIMP`` (default): one zero command (all gains and feed-forward zero, so a strapped hand can
  be released), then *exit motor mode*. While the fault stays latched the loop keeps polling the
  motors with zero commands (a zero command renders no torque whether or not motor mode is on).
- ``DAMPED``: Kp 0 and a small Kd (``SupervisorConfig.damped_kd_nms_per_rad``) with motor mode
  kept, sent every cycle while latched, for where the risk analysis prefers a slowly yielding
  arm to a free one. Acknowledging the fault (RECOVER) then takes the arm to ``LIMP``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Literal

from backend.control.errors import LimitsError
from hardware.arm import DEFAULT_GEOMETRY, ArmGeometry
from hardware.gpio_estop import Wiring

__all__ = [
    "ArmCalibration",
    "ArmConfig",
    "CanArmConfig",
    "ControlConfig",
    "ControllerConfig",
    "DeviceEStopConfig",
    "JointCalibration",
    "LoopConfig",
    "Pair",
    "PatientLimits",
    "SafeStateKind",
    "SafetyLimits",
    "SimArmConfig",
    "SupervisorConfig",
]

Pair = tuple[float, float]
"""A per-joint pair (joint 1, joint 2), in the unit its name says."""


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not (isinstance(v, int | float) and math.isfinite(v)):
            raise ValueError(f"{name} must be finite, got {v!r}")


def _positive(name: str, *values: float) -> None:
    _finite(name, *values)
    for v in values:
        if not v > 0.0:
            raise ValueError(f"{name} must be positive, got {v!r}")


# ------------------------------------------------------------------------------ calibration


@dataclass(frozen=True, slots=True)
class JointCalibration:
    """How one joint angle follows from its motor's output-shaft angle.

    ``q_rad = sign * p_motor_rad + offset_rad``; torques and velocities scale by ``sign`` (gains
    are unchanged, sign² = 1). For joint 2 the offset includes the four-bar's input-link offset
    (the crank angle at the zero pose) when the motor zero was set with the crank elsewhere.

    Attributes:
        motor_id: CAN ID of the joint's motor (1…255).
        sign: +1 or -1, motor direction relative to the joint's counter-clockwise positive.
        offset_rad: joint angle when the motor reads zero, radians.
        name: joint name for messages.
    """

    motor_id: int
    sign: Literal[1, -1] = 1
    offset_rad: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.motor_id <= 0xFF:
            raise ValueError(f"motor_id must be in 1…255, got {self.motor_id}")
        if self.sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {self.sign}")
        _finite("offset_rad", self.offset_rad)

    def joint_from_motor_rad(self, p_motor_rad: float) -> float:
        """Joint angle (rad) of a motor output-shaft angle (rad)."""
        return self.sign * p_motor_rad + self.offset_rad

    def motor_from_joint_rad(self, q_rad: float) -> float:
        """Motor output-shaft angle (rad) of a joint angle (rad)."""
        return self.sign * (q_rad - self.offset_rad)


@dataclass(frozen=True, slots=True)
class ArmCalibration:
    """The two joints' calibration (commissioning data, not math; see STIFFNESS.md)."""

    joints: tuple[JointCalibration, JointCalibration] = (
        JointCalibration(motor_id=1, name="shoulder"),
        JointCalibration(motor_id=2, name="elbow"),
    )

    def __post_init__(self) -> None:
        if self.joints[0].motor_id == self.joints[1].motor_id:
            raise ValueError("the two joints need different motor IDs")


# ------------------------------------------------------------------------------ limits


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """Limits checked by the supervisor every cycle (clinic-wide; patients may only tighten).

    Attributes:
        tau_max_nm: largest commanded (predicted) or measured joint torque, N m, per joint.
        kp_max_nm_per_rad: largest joint stiffness gain, N m/rad, per joint.
        kd_max_nms_per_rad: largest joint damping gain, N m s/rad, per joint.
        q_min_rad / q_max_rad: virtual walls on the joint angles, rad, per joint.
        endpoint_speed_max_m_per_s: largest endpoint speed while armed, m/s.
        force_max_n: largest interaction force magnitude while armed, N.
    """

    tau_max_nm: Pair = (20.0, 20.0)
    kp_max_nm_per_rad: Pair = (500.0, 500.0)
    kd_max_nms_per_rad: Pair = (5.0, 5.0)
    q_min_rad: Pair = DEFAULT_GEOMETRY.q_min_rad
    q_max_rad: Pair = DEFAULT_GEOMETRY.q_max_rad
    endpoint_speed_max_m_per_s: float = 1.0
    force_max_n: float = 100.0

    def __post_init__(self) -> None:
        _positive("tau_max_nm", *self.tau_max_nm)
        _positive("kp_max_nm_per_rad", *self.kp_max_nm_per_rad)
        _positive("kd_max_nms_per_rad", *self.kd_max_nms_per_rad)
        _finite("q_min_rad", *self.q_min_rad)
        _finite("q_max_rad", *self.q_max_rad)
        if not all(lo < hi for lo, hi in zip(self.q_min_rad, self.q_max_rad, strict=True)):
            raise ValueError("virtual walls need q_min_rad < q_max_rad per joint")
        _positive("endpoint_speed_max_m_per_s", self.endpoint_speed_max_m_per_s)
        _positive("force_max_n", self.force_max_n)

    def tightened(self, patient: PatientLimits) -> SafetyLimits:  # noqa: C901 - one flat check per limit, read together
        """These limits with a patient's tighter values applied.

        Raises:
            LimitsError: a patient value is looser than the clinic's (never silently clamped).
        """
        loose: list[str] = []

        def upper(name: str, clinic: Pair, value: Pair | None) -> Pair:
            if value is None:
                return clinic
            if any(v > c for v, c in zip(value, clinic, strict=True)):
                loose.append(f"{name} {value} > clinic {clinic}")
            return value

        def lower(name: str, clinic: Pair, value: Pair | None) -> Pair:
            if value is None:
                return clinic
            if any(v < c for v, c in zip(value, clinic, strict=True)):
                loose.append(f"{name} {value} < clinic {clinic}")
            return value

        def scalar(name: str, clinic: float, value: float | None) -> float:
            if value is None:
                return clinic
            if value > clinic:
                loose.append(f"{name} {value} > clinic {clinic}")
            return value

        out = SafetyLimits(
            tau_max_nm=upper("tau_max_nm", self.tau_max_nm, patient.tau_max_nm),
            kp_max_nm_per_rad=upper(
                "kp_max_nm_per_rad", self.kp_max_nm_per_rad, patient.kp_max_nm_per_rad
            ),
            kd_max_nms_per_rad=upper(
                "kd_max_nms_per_rad", self.kd_max_nms_per_rad, patient.kd_max_nms_per_rad
            ),
            q_min_rad=lower("q_min_rad", self.q_min_rad, patient.q_min_rad),
            q_max_rad=upper("q_max_rad", self.q_max_rad, patient.q_max_rad),
            endpoint_speed_max_m_per_s=scalar(
                "endpoint_speed_max_m_per_s",
                self.endpoint_speed_max_m_per_s,
                patient.endpoint_speed_max_m_per_s,
            ),
            force_max_n=scalar("force_max_n", self.force_max_n, patient.force_max_n),
        )
        if loose:
            raise LimitsError("patient limits may only tighten the clinic's: " + "; ".join(loose))
        return out


@dataclass(frozen=True, slots=True)
class PatientLimits:
    """A therapist's per-patient limits; ``None`` keeps the clinic value (see SafetyLimits)."""

    tau_max_nm: Pair | None = None
    kp_max_nm_per_rad: Pair | None = None
    kd_max_nms_per_rad: Pair | None = None
    q_min_rad: Pair | None = None
    q_max_rad: Pair | None = None
    endpoint_speed_max_m_per_s: float | None = None
    force_max_n: float | None = None


# ------------------------------------------------------------------------------ behaviour


class SafeStateKind(enum.StrEnum):
    """Which safe state the supervisor commands (see the module docstring)."""

    LIMP = "limp"
    DAMPED = "damped"


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Watchdogs and safe-state behaviour.

    Attributes:
        safe_state: LIMP (default) or DAMPED.
        damped_kd_nms_per_rad: Kd of the DAMPED safe state, N m s/rad.
        heartbeat_timeout_s: the controlling session's heartbeat lease, s; lost while armed is
            a fault, lost while disarmed releases the lease.
        max_consecutive_overruns: this many overrun cycles in a row is a LOOP_OVERRUN fault.
        overrun_window_cycles / overrun_share_max: more than this share of overruns in the last
            window of cycles is a LOOP_OVERRUN fault.
        max_cycle_gap_s: a gap between two consecutive cycles longer than this is a
            LOOP_OVERRUN fault at once (the motors held a stale setpoint for that long).
        command_max_age_s: a command older than this when it reaches the loop is discarded.
        auto_confirm_calibration: confirm calibration at start-up (simulator only; CanArm
            refuses it).
        calibration_reference_rad: the homing reference pose (the real arm: the zero pose). After
            power-up each motor's angle is known only modulo one motor turn through the gearbox
            (36 deg at 10:1): calibration is confirmed only while every joint reads within
            ``calibration_tolerance_rad`` of its reference, else it is refused with the
            reading, so a joint off by a whole turn can never be confirmed. None: no check.
        calibration_tolerance_rad: allowed distance from the reference per joint, rad (default
            13.5 deg: three quarters of half a motor turn at 10:1).
        arm_max_speed_rad_s: arming is refused while a joint moves faster than this, rad/s
            (default 0.35, 20 deg/s): HOLD would catch a moving arm at once and jerk the
            patient's arm to a stop.
    """

    safe_state: SafeStateKind = SafeStateKind.LIMP
    damped_kd_nms_per_rad: Pair = (0.3, 0.2)
    heartbeat_timeout_s: float = 0.5
    max_consecutive_overruns: int = 50
    overrun_window_cycles: int = 1000
    overrun_share_max: float = 0.5
    max_cycle_gap_s: float = 0.030
    command_max_age_s: float = 1.0
    auto_confirm_calibration: bool = False
    calibration_reference_rad: Pair | None = None
    calibration_tolerance_rad: float = 0.75 * math.pi / 10.0
    arm_max_speed_rad_s: float = 0.35

    def __post_init__(self) -> None:
        _finite("damped_kd_nms_per_rad", *self.damped_kd_nms_per_rad)
        _positive("arm_max_speed_rad_s", self.arm_max_speed_rad_s)
        if min(self.damped_kd_nms_per_rad) < 0:
            raise ValueError("damped_kd_nms_per_rad must be non-negative")
        _positive("heartbeat_timeout_s", self.heartbeat_timeout_s)
        _positive("max_cycle_gap_s", self.max_cycle_gap_s)
        _positive("command_max_age_s", self.command_max_age_s)
        if self.max_consecutive_overruns < 1 or self.overrun_window_cycles < 1:
            raise ValueError("overrun thresholds must be at least 1")
        if not 0.0 < self.overrun_share_max <= 1.0:
            raise ValueError("overrun_share_max must be in (0, 1]")


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Ramps and HOLD gains.

    Attributes:
        ramp_s: duration of every gain or mode ramp, s.
        hold_kp_nm_per_rad / hold_kd_nms_per_rad: HOLD mode's modest gains, per joint.
    """

    ramp_s: float = 1.0
    hold_kp_nm_per_rad: Pair = (20.0, 15.0)
    hold_kd_nms_per_rad: Pair = (0.6, 0.4)

    def __post_init__(self) -> None:
        _positive("ramp_s", self.ramp_s)
        _finite("hold gains", *self.hold_kp_nm_per_rad, *self.hold_kd_nms_per_rad)
        if min(*self.hold_kp_nm_per_rad, *self.hold_kd_nms_per_rad) < 0:
            raise ValueError("HOLD gains must be non-negative")


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """Timing of the fixed-rate loop.

    Attributes:
        rate_hz: loop rate (500 default, 1000 supported).
        spin_s: the loop sleeps until this long before a deadline, then spins, s.
        overrun_tolerance_s: a cycle whose start is later than its deadline by more than this
            counts as an overrun, s (default: a quarter period).
        snapshot_period_s: how often a state snapshot is published, s.
        blackbox_period_s: how often a black-box batch is published, s.
        realtime_priority: the spawned control process asks the kernel for SCHED_FIFO at
            this priority (1–99), so that no normal process (the web service, viewers, a
            browser) can delay a cycle; None: normal scheduling. Needs root or
            CAP_SYS_NICE / an RLIMIT_RTPRIO (the systemd unit sets ``LimitRTPRIO``); when
            refused the loop runs at normal priority and says so in its start event.
        cpu_affinity: CPUs the spawned control process may run on (None: all).
    """

    rate_hz: float = 500.0
    spin_s: float = 0.0003
    overrun_tolerance_s: float | None = None
    snapshot_period_s: float = 0.02
    blackbox_period_s: float = 0.05
    realtime_priority: int | None = 40
    cpu_affinity: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        _positive("rate_hz", self.rate_hz)
        if self.rate_hz > 2000.0:
            raise ValueError("the bus caps a two-motor loop at about 2 kHz")
        _finite("spin_s", self.spin_s)
        _positive("snapshot_period_s", self.snapshot_period_s)
        _positive("blackbox_period_s", self.blackbox_period_s)
        if self.realtime_priority is not None and not 1 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be 1..99, got {self.realtime_priority}")
        if self.cpu_affinity is not None and (not self.cpu_affinity or min(self.cpu_affinity) < 0):
            raise ValueError("cpu_affinity must list at least one CPU (numbers >= 0)")

    @property
    def period_s(self) -> float:
        """The cycle period, s."""
        return 1.0 / self.rate_hz

    @property
    def tolerance_s(self) -> float:
        """The lateness that counts as an overrun, s."""
        if self.overrun_tolerance_s is not None:
            return self.overrun_tolerance_s
        return 0.25 * self.period_s


@dataclass(frozen=True, slots=True)
class CanArmConfig:
    """The real arm on a CAN interface.

    Attributes:
        interface / channel / bitrate: python-can bus (e.g. socketcan, can0).
        calibration: motor → joint signs and offsets.
        motor_model: the motors' model name in ``hardware.ak70_10.MOTOR_MODELS``.
        torque_range_nm: the firmware's real torque range ±t (None: the model table's).
        reply_timeout_s / miss_threshold / over_temperature_c: driver settings.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    calibration: ArmCalibration = field(default_factory=ArmCalibration)
    motor_model: str = "AK70-10"
    torque_range_nm: float | None = None
    reply_timeout_s: float = 0.0015
    miss_threshold: int = 3
    over_temperature_c: float = 70.0


@dataclass(frozen=True, slots=True)
class SimArmConfig:
    """The simulated arm: the same driver over python-can's virtual bus to firmware twins.

    Attributes:
        channel: virtual-bus channel name (unique per simulated arm; None: a fresh one).
        calibration: as for the real arm (identity by default).
        q_initial_rad: the plant's initial joint angles, rad.
        reply_timeout_s / miss_threshold: driver settings.
        with_ft_sensor: simulate an endpoint force/torque sensor.
        pinned: start in the validation rig's pinned mode (endpoint held by a stiff pin).
        test_hooks: accept :class:`~backend.control.messages.InjectFault` (tests only).
        twin_mode: ``"lockstep"`` (default): the twins answer each frame synchronously as the
            driver sends it (inside the bus's ``send``) and the plant advances by the elapsed
            wall time before answering an exchange's first frame and after each exchange, all
            in the loop's thread (readings carry the plant's time); ``"thread"``: the twins
            run in their own real-time thread (replies arrive asynchronously, but they share
            the GIL with the loop: expect jitter and late replies on a small machine).
        reply_arbitration_id: the twins' reply ID (both exist in the field; ``"zero"`` lets a
            bus monitor tell replies from commands).
        max_external_force_n: largest virtual-hand force accepted, N.
        viscous_nm_s_per_rad: the plant's gear-side viscous friction (a free arm slows down).
    """

    channel: str | None = None
    calibration: ArmCalibration = field(default_factory=ArmCalibration)
    q_initial_rad: Pair = (math.radians(30.0), math.radians(30.0))
    reply_timeout_s: float = 0.0015
    miss_threshold: int = 3
    with_ft_sensor: bool = True
    pinned: bool = False
    test_hooks: bool = False
    twin_mode: Literal["lockstep", "thread"] = "lockstep"
    reply_arbitration_id: Literal["motor_id", "zero"] = "zero"
    max_external_force_n: float = 300.0
    viscous_nm_s_per_rad: Pair = (0.05, 0.05)


ArmConfig = CanArmConfig | SimArmConfig


MAX_DEVICE_ESTOP_DEBOUNCE_S = 0.1
"""The longest release debounce accepted, s (a press never waits for it)."""


@dataclass(frozen=True, slots=True)
class DeviceEStopConfig:
    """The device's own e-stop button: a normally-closed contact on a GPIO line of the Pi
    (SAFETY.md rule 7; :mod:`hardware.gpio_estop`, :mod:`backend.control.device_estop`).

    Attributes:
        pin_bcm: the GPIO number, BCM numbering (GPIO17 is 17).
        wiring: the contact to ground with a pull-up (default) or to 3.3 V with a pull-down.
        internal_pull: the Pi's own pull resistor (default) or one fitted on the board.
        debounce_s: a release counts once the circuit has stayed closed this long, s (a press,
            or a broken wire, acts at the next cycle whatever this is).
    """

    pin_bcm: int
    wiring: Wiring = Wiring.NC_TO_GROUND
    internal_pull: bool = True
    debounce_s: float = 0.02

    def __post_init__(self) -> None:
        if not 0 <= self.pin_bcm <= 27:
            raise ValueError(
                f"pin_bcm must be a GPIO of the Pi's header (0…27), got {self.pin_bcm}"
            )
        _finite("debounce_s", self.debounce_s)
        if not 0.0 <= self.debounce_s <= MAX_DEVICE_ESTOP_DEBOUNCE_S:
            raise ValueError(
                f"debounce_s must be in [0, {MAX_DEVICE_ESTOP_DEBOUNCE_S}] s, got {self.debounce_s}"
            )


@dataclass(frozen=True, slots=True)
class ControlConfig:
    """Everything the control process needs, passed to it at start."""

    arm: ArmConfig = field(default_factory=SimArmConfig)
    geometry: ArmGeometry = DEFAULT_GEOMETRY
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    device_estop: DeviceEStopConfig | None = None
    """The device's e-stop button; None: there is none (the simulator's default)."""

    def replace(self, **changes: object) -> ControlConfig:
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]
