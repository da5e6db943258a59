"""The arm interface the control loop talks to, and the real arm (layer: backend control
process, on top of the hardware driver).

- :class:`Arm` — the protocol: :meth:`~Arm.enable`, :meth:`~Arm.cycle` (one command to both
  joints, both replies back), :meth:`~Arm.safe_state`, :meth:`~Arm.disable`, :meth:`~Arm.close`,
  and :attr:`~Arm.simulation`. Faults come back as values in every :class:`ArmReading`, never
  as exceptions.
- :class:`Simulation` — what only a simulated arm offers (``Arm.simulation``; ``None`` on the
  real arm): the simulated world's inputs (the virtual patient's hand, the rig's pin) and the
  test hooks (injected faults, stalls). The control loop hands it the simulation commands and
  never asks which kind of arm it has.
- :class:`CanArm` — the real driver (:class:`hardware.can_driver.MotorBus`) plus the
  calibration (joint angle = sign · motor angle + offset; see
  :class:`~backend.control.config.JointCalibration`).
- :class:`~backend.control.sim_arm.SimulatedArm` — the *same* :class:`CanArm` and driver over
  python-can's virtual bus, talking to the firmware twins that drive the arm plant, with its
  :class:`Simulation` (:mod:`backend.control.sim_arm`).

:func:`make_arm` is the one place that chooses, from a typed config.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

from backend.control.config import (
    ArmCalibration,
    ArmConfig,
    CanArmConfig,
    Pair,
    SimArmConfig,
)
from hardware.ak70_10 import MotorModel, motor_model
from hardware.arm import ArmGeometry
from hardware.can_driver import (
    BusConfig,
    CycleResult,
    DriverSettings,
    FaultKind,
    MotorBus,
    MotorCommand,
    MotorConfig,
)

if TYPE_CHECKING:
    from backend.control.controllers import ModeManager
    from backend.control.estimator import ArmState
    from backend.control.messages import InjectFault, PinEndpoint, SetExternalForce
    from backend.control.sim_arm import SimulatedArm

__all__ = [
    "Arm",
    "ArmFault",
    "ArmFaultKind",
    "ArmReading",
    "CanArm",
    "JointCommand",
    "Simulation",
    "make_arm",
]

_log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------ values


@dataclass(frozen=True, slots=True)
class JointCommand:
    """One MIT-mode command per joint, joint side (calibration applied by the arm).

    The firmware renders tau_i = kp_i (q_des_i - q_i) + kd_i (qd_des_i - qd_i) + tau_ff_i.
    """

    q_des_rad: Pair = (0.0, 0.0)
    qd_des_rad_per_s: Pair = (0.0, 0.0)
    kp_nm_per_rad: Pair = (0.0, 0.0)
    kd_nms_per_rad: Pair = (0.0, 0.0)
    tau_ff_nm: Pair = (0.0, 0.0)

    @classmethod
    def zero(cls) -> JointCommand:
        """All gains and feed-forward zero: the arm is free (the safe command)."""
        return _ZERO

    def values(self) -> tuple[float, ...]:
        """All ten numbers, field by field."""
        return (
            *self.q_des_rad,
            *self.qd_des_rad_per_s,
            *self.kp_nm_per_rad,
            *self.kd_nms_per_rad,
            *self.tau_ff_nm,
        )

    def is_finite(self) -> bool:
        """Whether every number is finite."""
        return all(map(math.isfinite, self.values()))

    def is_zero_gain(self) -> bool:
        """Kp, Kd and feed-forward all exactly zero (no torque whatever the state)."""
        return not any((*self.kp_nm_per_rad, *self.kd_nms_per_rad, *self.tau_ff_nm))

    def torque_nm(self, q_rad: Pair, qd_rad_per_s: Pair) -> Pair:
        """The torque the firmware would render at state (q, qd), N m, per joint."""
        out = [
            self.kp_nm_per_rad[i] * (self.q_des_rad[i] - q_rad[i])
            + self.kd_nms_per_rad[i] * (self.qd_des_rad_per_s[i] - qd_rad_per_s[i])
            + self.tau_ff_nm[i]
            for i in (0, 1)
        ]
        return (out[0], out[1])


_ZERO = JointCommand()


class ArmFaultKind(enum.StrEnum):
    """Faults an arm reports (the driver's kinds plus the arm layer's own)."""

    MISSED_REPLIES = "missed_replies"
    MOTOR_ERROR = "motor_error"
    OVER_TEMPERATURE = "over_temperature"
    TRANSMIT_FAILURE = "transmit_failure"
    RECEIVE_FAILURE = "receive_failure"
    ERROR_FRAME = "error_frame"
    BUS_OFF = "bus_off"
    DECODE_ERROR = "decode_error"
    INVALID_COMMAND = "invalid_command"
    CODEC_CLAMP = "codec_clamp"
    ENABLE_FAILED = "enable_failed"
    SIMULATOR_ERROR = "simulator_error"


_FROM_DRIVER: Mapping[FaultKind, ArmFaultKind] = {k: ArmFaultKind(k.value) for k in FaultKind}


@dataclass(frozen=True, slots=True)
class ArmFault:
    """One fault an arm observed.

    Attributes:
        kind: the fault class.
        joint: 0 or 1 for a joint's motor, ``None`` for the bus.
        t_monotonic_s: when, ``time.monotonic`` clock, s.
        message: human-readable detail.
    """

    kind: ArmFaultKind
    joint: int | None
    t_monotonic_s: float
    message: str


@dataclass(frozen=True, slots=True)
class ArmReading:
    """The arm's state after one exchange (joint side, calibration applied).

    Attributes:
        t_monotonic_s: when the motors' state was sampled (``CycleResult.sampled_monotonic_s``:
            right after the last command frame was sent), s.
        q_rad / qd_rad_per_s / tau_nm: latest known joint angle, velocity, measured torque per
            joint (the previous value when a motor did not answer this time; see ``fresh``).
        fresh: whether each motor answered in this exchange.
        valid: whether each motor has ever answered (before that its values are zeros).
        temperature_c: latest reported driver temperature, °C (None: DLC-6 firmware / no reply).
        force_sensor_n: the endpoint F/T sensor's planar force, base frame, the force the arm
            applies to the environment, N; ``None`` without a sensor.
        faults: faults observed in this exchange.
    """

    t_monotonic_s: float
    q_rad: Pair
    qd_rad_per_s: Pair
    tau_nm: Pair
    fresh: tuple[bool, bool]
    valid: tuple[bool, bool]
    temperature_c: tuple[float | None, float | None]
    force_sensor_n: Pair | None
    faults: tuple[ArmFault, ...]

    def with_faults(self, *faults: ArmFault) -> ArmReading:
        """This reading with more faults observed."""
        return replace(self, faults=(*self.faults, *faults))


class Arm(Protocol):
    """What the control loop needs from an arm. Never raises for run-time faults."""

    def enable(self) -> ArmReading:
        """Zero command, enter motor mode, zero command (see ``MotorBus.enable``)."""
        ...

    def cycle(self, command: JointCommand) -> ArmReading:
        """Send ``command`` to both joints and collect both replies."""
        ...

    def safe_state(self) -> ArmReading:
        """Zero gains and feed-forward, then exit motor mode. The one path; never raises."""
        ...

    def disable(self) -> ArmReading:
        """The same as :meth:`safe_state`."""
        ...

    def close(self) -> None:
        """Release the bus (does not send anything)."""
        ...

    @property
    def simulation(self) -> Simulation | None:
        """The simulator's inputs and test hooks; ``None`` on a real arm."""
        ...


class Simulation(Protocol):
    """What only a simulated arm offers the control loop (``Arm.simulation``).

    Its effects on the simulated world happen inside the arm's own exchanges (``enable``,
    ``cycle``, ``safe_state``), before the frames go out: the control loop's cycle is the same
    code for both arms.
    """

    def apply(
        self, command: SetExternalForce | PinEndpoint | InjectFault, *, motors_enabled: bool
    ) -> str | None:
        """Carry out one simulation command (``motors_enabled``: whether the supervisor has
        the motors in motor mode). Returns what to log as a SIMULATION event (None: nothing).

        Raises:
            ValueError: the command is refused (the message says why).
        """
        ...

    def follow_patient(self, modes: ModeManager, state: Callable[[], ArmState]) -> None:
        """Before every exchange, put the hand force of the running exercise's virtual patient
        (``modes.exercise``, at the loop's latest ``state()``) on the endpoint; when there is
        none, release a force it had put there."""
        ...


# ------------------------------------------------------------------------------ CAN arm


class CanArm:
    """Two AK-series joints over :class:`hardware.can_driver.MotorBus`, with calibration.

    Args:
        bus: the driver (owned: closed by :meth:`close`).
        calibration: motor → joint mapping; its motor IDs must be the bus's.
        force_sensor: optional callable returning the F/T sensor's planar force (arm on the
            environment, base frame, N) or ``None``.
    """

    def __init__(
        self,
        bus: MotorBus,
        calibration: ArmCalibration,
        *,
        force_sensor: Callable[[], Pair | None] | None = None,
    ) -> None:
        ids = tuple(j.motor_id for j in calibration.joints)
        if set(ids) != set(bus.motor_ids):
            raise ValueError(f"calibration motor IDs {ids} differ from the bus's {bus.motor_ids}")
        self._bus = bus
        self._cal = calibration
        self._ids = ids
        self._force_sensor = force_sensor
        self._q: list[float] = [0.0, 0.0]
        self._qd: list[float] = [0.0, 0.0]
        self._tau: list[float] = [0.0, 0.0]
        self._temp: list[float | None] = [None, None]
        self._valid = [False, False]

    @property
    def driver(self) -> MotorBus:
        """The underlying driver."""
        return self._bus

    @property
    def simulation(self) -> Simulation | None:
        """None: a real arm has no simulation inputs."""
        return None

    def enable(self) -> ArmReading:
        """Zero command → enter motor mode → zero command. A failure is an ENABLE_FAILED fault."""
        result = self._bus.enable()
        reading = self._reading(result)
        if result.faults or not result.all_replied:
            extra = ArmFault(
                ArmFaultKind.ENABLE_FAILED,
                None,
                time.monotonic(),
                "enable did not complete: not every motor answered without a fault",
            )
            reading = reading.with_faults(extra)
        return reading

    def cycle(self, command: JointCommand) -> ArmReading:
        """One exchange: both joints' commands out, both replies in."""
        cmds: dict[int, MotorCommand] = {}
        for i, cal in enumerate(self._cal.joints):
            s = float(cal.sign)
            cmds[cal.motor_id] = MotorCommand(
                p_des_rad=cal.motor_from_joint_rad(command.q_des_rad[i]),
                v_des_rad_per_s=s * command.qd_des_rad_per_s[i],
                kp_nm_per_rad=command.kp_nm_per_rad[i],
                kd_nms_per_rad=command.kd_nms_per_rad[i],
                t_ff_nm=s * command.tau_ff_nm[i],
            )
        return self._reading(self._bus.cycle(cmds))

    def safe_state(self) -> ArmReading:
        """Zero command, then exit motor mode (``MotorBus.safe_state``). Never raises."""
        try:
            return self._reading(self._bus.safe_state())
        except Exception as exc:  # noqa: BLE001 - the one path to safety must not raise
            _log.exception("safe_state failed")
            return self._failed_reading(f"safe_state raised {exc!r}")

    def disable(self) -> ArmReading:
        """The same code path as :meth:`safe_state`."""
        return self.safe_state()

    def close(self) -> None:
        """Close the driver's bus."""
        self._bus.close()

    # ------------------------------------------------------------------ internals

    def _joint_of(self, motor_id: int | None) -> int | None:
        if motor_id is None:
            return None
        return self._ids.index(motor_id) if motor_id in self._ids else None

    def _reading(self, result: CycleResult) -> ArmReading:
        fresh = [False, False]
        for i, cal in enumerate(self._cal.joints):
            reply = result.replies.get(cal.motor_id)
            if reply is None:
                continue
            s = float(cal.sign)
            self._q[i] = cal.joint_from_motor_rad(reply.p_rad)
            self._qd[i] = s * reply.v_rad_per_s
            self._tau[i] = s * reply.tau_nm
            self._temp[i] = reply.temperature_c
            self._valid[i] = True
            fresh[i] = True
        faults = [
            ArmFault(_FROM_DRIVER[f.kind], self._joint_of(f.motor_id), f.t_monotonic_s, f.message)
            for f in result.faults
        ]
        faults.extend(
            ArmFault(
                ArmFaultKind.CODEC_CLAMP,
                self._joint_of(c.motor_id),
                result.finished_monotonic_s,
                f"motor {c.motor_id}: the codec clamped {sorted(c.fields)} (the supervisor "
                "should have prevented it)",
            )
            for c in result.clamps
        )
        force: Pair | None = None
        if self._force_sensor is not None:
            try:
                force = self._force_sensor()
            except Exception as exc:  # noqa: BLE001 - a sensor error is a fault value, not a crash
                faults.append(
                    ArmFault(
                        ArmFaultKind.SIMULATOR_ERROR, None, time.monotonic(), f"sensor: {exc!r}"
                    )
                )
        return ArmReading(
            t_monotonic_s=result.sampled_monotonic_s,
            q_rad=(self._q[0], self._q[1]),
            qd_rad_per_s=(self._qd[0], self._qd[1]),
            tau_nm=(self._tau[0], self._tau[1]),
            fresh=(fresh[0], fresh[1]),
            valid=(self._valid[0], self._valid[1]),
            temperature_c=(self._temp[0], self._temp[1]),
            force_sensor_n=force,
            faults=tuple(faults),
        )

    def _failed_reading(self, message: str) -> ArmReading:
        now = time.monotonic()
        return ArmReading(
            t_monotonic_s=now,
            q_rad=(self._q[0], self._q[1]),
            qd_rad_per_s=(self._qd[0], self._qd[1]),
            tau_nm=(self._tau[0], self._tau[1]),
            fresh=(False, False),
            valid=(self._valid[0], self._valid[1]),
            temperature_c=(self._temp[0], self._temp[1]),
            force_sensor_n=None,
            faults=(ArmFault(ArmFaultKind.TRANSMIT_FAILURE, None, now, message),),
        )


# ------------------------------------------------------------------------------ factory


def _can_arm(config: CanArmConfig) -> CanArm:
    model: MotorModel = motor_model(config.motor_model, t_max_nm=config.torque_range_nm)
    driver = MotorBus.open(
        BusConfig(interface=config.interface, channel=config.channel, bitrate=config.bitrate),
        [
            MotorConfig(motor_id=j.motor_id, model=model, name=j.name)
            for j in config.calibration.joints
        ],
        settings=DriverSettings(
            reply_timeout_s=config.reply_timeout_s,
            miss_threshold=config.miss_threshold,
            over_temperature_c=config.over_temperature_c,
        ),
    )
    return CanArm(driver, config.calibration)


def make_arm(config: ArmConfig, geometry: ArmGeometry) -> CanArm:
    """Build the arm a config describes: :class:`CanArm` or
    :class:`~backend.control.sim_arm.SimulatedArm`.

    Raises:
        hardware.can_errors.BusOpenError: the CAN interface cannot be opened.
    """
    if isinstance(config, SimArmConfig):
        return _simulated_arm(config, geometry)
    return _can_arm(config)


def _simulated_arm(config: SimArmConfig, geometry: ArmGeometry) -> SimulatedArm:
    # Imported here: the simulator is not needed (nor loaded) on the real robot.
    from backend.control.sim_arm import SimulatedArm

    return SimulatedArm(config, geometry)
