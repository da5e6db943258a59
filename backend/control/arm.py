"""The arm interface the control loop talks to, and its two implementations (layer: backend
control process, on top of the hardware driver).

- :class:`Arm` — the protocol: :meth:`~Arm.enable`, :meth:`~Arm.cycle` (one command to both
  joints, both replies back), :meth:`~Arm.safe_state`, :meth:`~Arm.disable`, :meth:`~Arm.close`.
  Faults come back as values in every :class:`ArmReading`, never as exceptions.
- :class:`CanArm` — the real driver (:class:`hardware.can_driver.MotorBus`) plus the
  calibration (joint angle = sign · motor angle + offset; see
  :class:`~backend.control.config.JointCalibration`).
- :class:`SimulatedArm` — the *same* :class:`CanArm` and driver over python-can's virtual bus,
  talking to the firmware twins (:mod:`hardware.sim.firmware_twin`) that drive the arm plant
  (:mod:`hardware.sim.plant`). It adds simulation-only hooks: an external endpoint force (the
  virtual patient's hand), the rig's pin, and fault injection for tests.

:func:`make_arm` is the one place that chooses, from a typed config.
"""

from __future__ import annotations

import enum
import errno
import logging
import math
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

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
    open_bus,
)

__all__ = [
    "Arm",
    "ArmFault",
    "ArmFaultKind",
    "ArmReading",
    "CanArm",
    "JointCommand",
    "SimulatedArm",
    "make_arm",
]

_log = logging.getLogger(__name__)

_PHYSICS_DT_S = 1e-4  # the twins' physics sub-step (FirmwareTwinGroup's default)
_MAX_ADVANCE_S = 0.05  # a stalled loop lets simulated time slip rather than catch up in a burst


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
            reading = _with_fault(reading, extra)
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
        except Exception as exc:  # the one path to safety must not raise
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
            except Exception as exc:  # a sensor error is a fault value, not a crash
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


def _with_fault(reading: ArmReading, fault: ArmFault) -> ArmReading:
    return ArmReading(
        t_monotonic_s=reading.t_monotonic_s,
        q_rad=reading.q_rad,
        qd_rad_per_s=reading.qd_rad_per_s,
        tau_nm=reading.tau_nm,
        fresh=reading.fresh,
        valid=reading.valid,
        temperature_c=reading.temperature_c,
        force_sensor_n=reading.force_sensor_n,
        faults=(*reading.faults, fault),
    )


# ------------------------------------------------------------------------------ simulated arm


class _FlakyBus:
    """A python-can bus proxy whose ``send`` can be made to fail (transmit-failure injection).

    Raises ``OSError(ENOBUFS)``, what SocketCAN raises when nothing ACKs; the driver wraps it.
    """

    def __init__(self, bus: Any, after_send: Callable[[], None] | None = None) -> None:
        self._bus = bus
        self.fail_sends = False
        self._after_send = after_send

    def send(self, msg: Any, timeout: float | None = None) -> None:
        if self.fail_sends:
            raise OSError(errno.ENOBUFS, "No buffer space available (injected)")
        self._bus.send(msg, timeout=timeout)
        if self._after_send is not None:
            self._after_send()

    def recv(self, timeout: float | None = None) -> Any:
        return self._bus.recv(timeout=timeout)

    @property
    def state(self) -> Any:
        return self._bus.state

    def shutdown(self) -> None:
        self._bus.shutdown()


class SimulatedArm(CanArm):
    """:class:`CanArm` over the virtual bus, talking to firmware twins that drive the arm plant.

    The control loop's driver exchanges frames with the twins over the virtual bus exactly as
    with real motors. ``SimArmConfig.twin_mode`` says who runs the twins: ``"lockstep"`` —
    they handle each frame as it is sent, in the caller's thread, and the plant advances by the
    elapsed wall time (capped at ``_MAX_ADVANCE_S``) before an exchange's first frame is
    answered (the reading is stamped with that plant time) and after each exchange (so that
    it keeps moving when a send fails); ``"thread"`` —
    ``FirmwareTwinGroup.start``'s real-time thread.

    Args:
        config: the simulated arm's configuration.
        geometry: the arm's geometry (the plant's).
    """

    def __init__(self, config: SimArmConfig, geometry: ArmGeometry) -> None:
        # Imported here: the simulator is not needed (nor loaded) on the real robot.
        from hardware.sim import ArmPlant, FtSensor, PlantParams
        from hardware.sim.firmware_twin import (
            FirmwareTwin,
            FirmwareTwinGroup,
            MotorStatePlantAdapter,
            TwinConfig,
        )

        channel = config.channel or f"rehab-sim-{uuid.uuid4().hex[:12]}"
        self.channel = channel
        self.config = config
        cal = config.calibration
        q_motor = [cal.joints[i].motor_from_joint_rad(config.q_initial_rad[i]) for i in (0, 1)]
        # The plant's q is the motors' output-shaft angle: identity calibration by default.
        self.plant = ArmPlant(
            PlantParams(geometry=geometry, viscous_nm_s_per_rad=config.viscous_nm_s_per_rad),
            q_rad=q_motor,
        )
        twins = [
            FirmwareTwin(
                TwinConfig(
                    motor_id=j.motor_id,
                    seed=j.motor_id,
                    reply_arbitration_id=config.reply_arbitration_id,
                )
            )
            for j in cal.joints
        ]
        self.twins = FirmwareTwinGroup(
            twins, channel=channel, plant=MotorStatePlantAdapter(self.plant)
        )
        self._sensor = FtSensor(seed=0) if config.with_ft_sensor else None
        self._lock = self.twins.lock
        if config.pinned:
            self.plant.pin_endpoint(self.plant.state.p_m)
        self._lockstep = config.twin_mode == "lockstep"
        self._closed = False
        self._flaky = _FlakyBus(
            open_bus(BusConfig(interface="virtual", channel=channel)),
            self._answer if self._lockstep else None,
        )
        self._last_advance_s = time.monotonic()
        self._sample_t_s: float | None = None  # the plant's time of this exchange's replies
        self._sim_errors: list[str] = []
        driver = MotorBus(
            self._flaky,  # type: ignore[arg-type]  # duck-typed python-can bus proxy
            [
                MotorConfig(motor_id=j.motor_id, model=motor_model("AK70-10"), name=j.name)
                for j in cal.joints
            ],
            settings=DriverSettings(
                reply_timeout_s=config.reply_timeout_s, miss_threshold=config.miss_threshold
            ),
        )
        super().__init__(
            driver, cal, force_sensor=self._read_sensor if self._sensor is not None else None
        )
        if not self._lockstep:
            self.twins.start()

    # ------------------------------------------------------------------ lock-step driving

    def _answer(self) -> None:
        """Lock-step: at an exchange's first frame the plant runs up to now under the commands
        it had; then the twins take the frame just sent and put their replies on the bus.

        A motor answers with its state when its frame arrives, so the reading is stamped with
        the plant's time of that state (``_after``), not with the driver's clock: the physics
        step itself takes ~1 ms (more on a busy machine) between the two. Advancing only after
        the exchange, as this did before, made every reading the previous cycle's state with
        this cycle's time: an uneven cycle showed as a speed dip and a spike (false speed
        peaks in the measures under CPU load).
        """
        if self._sample_t_s is None and not self._closed:
            self._advance()
            self._sample_t_s = self._last_advance_s
        try:
            self.twins.poll(time.monotonic())
        except Exception as exc:  # a simulator error is a fault value (no reply), not a crash
            self._sim_errors.append(f"firmware twin: {exc!r}")

    def _advance(self) -> None:
        """Run the plant for the wall time since the last advance (the plant's time is then
        ``_last_advance_s``: the sub-step remainder is kept for the next one)."""
        now = time.monotonic()
        dt = min(now - self._last_advance_s, _MAX_ADVANCE_S)
        self._last_advance_s = now
        steps = math.floor(dt / _PHYSICS_DT_S)
        if steps > 0:
            try:
                self.twins.advance(steps * _PHYSICS_DT_S, now_s=now)
            except Exception as exc:
                self._sim_errors.append(f"plant: {exc!r}")
            self._last_advance_s -= dt - steps * _PHYSICS_DT_S  # keep the remainder

    def _after(self, reading: ArmReading) -> ArmReading:
        sample_t_s, self._sample_t_s = self._sample_t_s, None
        if self._lockstep and not self._closed:
            if sample_t_s is not None:
                reading = replace(reading, t_monotonic_s=sample_t_s)
            self._advance()  # the plant keeps moving when no frame went out (a failed send)
        err = self.twins.thread_error
        if err is not None:
            self._sim_errors.append(f"firmware twin thread: {err!r}")
        while self._sim_errors:
            fault = ArmFault(
                ArmFaultKind.SIMULATOR_ERROR, None, time.monotonic(), self._sim_errors.pop(0)
            )
            reading = _with_fault(reading, fault)
        return reading

    def cycle(self, command: JointCommand) -> ArmReading:
        """One exchange, then (lock-step) the plant runs for the time since the last one."""
        return self._after(super().cycle(command))

    def enable(self) -> ArmReading:
        """As :meth:`CanArm.enable`, then (lock-step) the plant advances."""
        return self._after(super().enable())

    def safe_state(self) -> ArmReading:
        """As :meth:`CanArm.safe_state`, then (lock-step) the plant advances. Never raises."""
        reading = super().safe_state()
        try:
            return self._after(reading)
        except Exception:
            _log.exception("simulator step failed in safe_state")
            return reading

    # ------------------------------------------------------------------ simulation hooks

    def set_external_force_n(self, f_on_arm_n: Pair) -> None:
        """Hold a force on the endpoint (the virtual patient's hand), base frame, on the arm, N."""
        f = np.asarray(f_on_arm_n, dtype=np.float64)
        if f.shape != (2,) or not np.all(np.isfinite(f)):
            raise ValueError(f"external force must be two finite numbers, got {f_on_arm_n!r}")
        if float(np.hypot(f[0], f[1])) > self.config.max_external_force_n:
            raise ValueError(
                f"external force {f_on_arm_n!r} N exceeds the simulator's "
                f"{self.config.max_external_force_n} N"
            )
        with self._lock:
            self.plant.set_external_force(f)

    def pin_endpoint(self, p_m: Pair | None) -> None:
        """Hold the endpoint on the rig's stiff pin at ``p_m`` (m), or release it (``None``)."""
        with self._lock:
            if p_m is None:
                self.plant.release_pin()
            else:
                self.plant.pin_endpoint(p_m)

    def inject_motor_fault(self, joint: int, **changes: object) -> None:
        """Change a twin's ``FaultInjection`` fields (e.g. ``silent=True``, ``error_code=2``)."""
        self.twins.set_faults(self._cal.joints[joint].motor_id, **changes)

    def reset_pose(self, q_rad: Pair) -> None:
        """Put the plant at rest at joint angles ``q_rad`` (tests; identity calibration)."""
        cal = self._cal.joints
        q_motor = [cal[i].motor_from_joint_rad(q_rad[i]) for i in (0, 1)]
        with self._lock:
            self.plant.reset(q_motor)
            for i, twin in enumerate(self.twins.twins.values()):
                twin.state.q_rad, twin.state.qd_rad_per_s = q_motor[i], 0.0

    def set_transmit_failure(self, failing: bool) -> None:
        """Make every ``send`` fail (as SocketCAN with ENOBUFS) or work again."""
        self._flaky.fail_sends = failing

    def clear_injected_faults(self) -> None:
        """Clear every injected fault."""
        self.twins.reset_faults()
        self._flaky.fail_sends = False

    def plant_q_rad(self) -> Pair:
        """The plant's true link-side joint angles, rad (for tests)."""
        with self._lock:
            q = self.plant.state.q_rad
        return (float(q[0]), float(q[1]))

    def _read_sensor(self) -> Pair | None:
        if self._sensor is None:
            return None
        err = self.twins.thread_error
        if err is not None:
            raise RuntimeError(f"firmware twin thread died: {err!r}")
        with self._lock:
            f_on_arm_n = self.plant.endpoint_force_n()  # = state.f_endpoint_n, no snapshot
        return self._sensor.measure_planar_n(f_on_arm_n)

    def close(self) -> None:
        """Stop the twins and close both bus connections."""
        if self._closed:
            return
        self._closed = True
        super().close()
        self.twins.close()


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
    """Build the arm a config describes: :class:`CanArm` or :class:`SimulatedArm`.

    Raises:
        hardware.can_errors.BusOpenError: the CAN interface cannot be opened.
    """
    if isinstance(config, SimArmConfig):
        return SimulatedArm(config, geometry)
    return _can_arm(config)
