"""Layer: simulator. A twin of the AK70-10 MIT-mode firmware on the python-can virtual bus.

:class:`FirmwareTwin` is one motor's firmware: it decodes command and special frames with the
codec (so commands are quantised exactly as on the wire), renders the MIT PD law
τ = Kp(p_des − p) + Kd(v_des − v) + t_ff saturated to the model's torque range, runs the
CAN-timeout watchdog (0 = disabled, as delivered), a first-order thermal model, and the fault
injections of :class:`FaultInjection`. It replies after every frame it receives, like the real
firmware (DLC 6 or 8, reply arbitration ID 0 or the motor ID). It is pure: no bus, no clock.

:class:`FirmwareTwinGroup` owns the twins of one bus, one connection to the virtual bus (through
:class:`hardware.can_driver.FramePort`, so no python-can here) and a pluggable :class:`Plant`,
sub-stepped at ``physics_dt_s`` (10 kHz by default); with two twins and a :class:`PairLawPlant`
(``ArmPlant``) the sub-steps of one advance run in the plant's plain-float hot path, with the
same arithmetic as the per-sub-step reference path. Drive it either explicitly
(:meth:`~FirmwareTwinGroup.poll` and :meth:`~FirmwareTwinGroup.advance`, deterministic) or in
real time in its own thread (:meth:`~FirmwareTwinGroup.start` / :meth:`~FirmwareTwinGroup.stop`).

Position convention: the plant's q is the physical output-shaft angle; the twin reports
p = q − zero_offset, where the offset is set by the "set zero" frame.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hardware.ak70_10 import (
    CODECS,
    CodecError,
    CommandValues,
    MitCodec,
    MotorModel,
    SpecialFrame,
    motor_model,
)
from hardware.can_driver import BusConfig, FramePort, RawFrame
from hardware.can_errors import BusIOError

__all__ = [
    "FaultInjection",
    "FirmwareTwin",
    "FirmwareTwinGroup",
    "InertiaPlant",
    "MotorState",
    "MotorStatePlant",
    "MotorStatePlantAdapter",
    "PairLawPlant",
    "PairTorqueLaw",
    "Plant",
    "TwinConfig",
]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_ZERO_COMMAND = CommandValues(0.0, 0.0, 0.0, 0.0, 0.0)


class Plant(Protocol):
    """What the twins drive: the mechanics behind the motors' output shafts.

    ``step`` advances the plant by ``dt_s`` seconds under the output-shaft torques ``tau_nm``
    (shape (n,), N·m, one per motor in the group's order) and returns ``(q_rad, qd_rad_per_s)``,
    the output-shaft angles (rad) and velocities (rad/s) after the step, each shape (n,).
    The group calls it once per physics sub-step (``dt_s`` = 1e-4 s by default). If the plant
    also has ``motor_state() -> (q_rad, qd_rad_per_s)``, the group reads the initial state from it.
    """

    def step(self, tau_nm: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]: ...


PairTorqueLaw = Callable[[float, float, float, float], tuple[float, float]]
"""Output-shaft torques from the output-shaft state: ``(tau1_nm, tau2_nm) = f(q1_rad, q2_rad,
qd1_rad_per_s, qd2_rad_per_s)``, plain floats (``hardware.sim.plant.MotorTorqueLaw``)."""


@runtime_checkable
class PairLawPlant(Protocol):
    """A two-motor plant with a hot path (the shape of ``hardware.sim.plant.ArmPlant.advance``).

    ``advance(law, steps=n, dt_s=dt)`` runs n steps of dt seconds, each under the torques ``law``
    returns for the state at its start, and returns the final ``(q1, q2, qd1, qd2)``: exactly n
    :meth:`Plant.step` calls, with no arrays in between. A group of two twins whose plant (or
    :class:`MotorStatePlantAdapter`'s plant) has it renders the firmware law through it.
    """

    def advance(
        self, law: PairTorqueLaw, *, steps: int, dt_s: float
    ) -> tuple[float, float, float, float]: ...


class MotorStatePlant(Protocol):
    """A plant that returns a state object from ``step`` and reports the encoders separately
    (the shape of ``hardware.sim.plant.ArmPlant``)."""

    def step(self, tau_nm: FloatArray, dt_s: float) -> object: ...

    def motor_state(self) -> tuple[FloatArray, FloatArray]: ...


class MotorStatePlantAdapter:
    """Adapts a :class:`MotorStatePlant` (e.g. ``ArmPlant``) to :class:`Plant`."""

    def __init__(self, plant: MotorStatePlant) -> None:
        self.plant = plant

    def step(self, tau_nm: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """``plant.step(tau_nm, dt_s)``, then the encoders' (q_rad, qd_rad_per_s), shape (n,)."""
        self.plant.step(tau_nm, dt_s)
        return self.plant.motor_state()

    def motor_state(self) -> tuple[FloatArray, FloatArray]:
        """The encoders' current (q_rad, qd_rad_per_s)."""
        return self.plant.motor_state()


class InertiaPlant:
    """n independent rotating inertias with viscous damping (the twins' default plant).

    J_i q̈_i = τ_i − b_i q̇_i, semi-implicit Euler.

    Args:
        inertia_kg_m2: J per joint, kg·m², shape (n,).
        damping_nms_per_rad: b per joint, N·m·s/rad, shape (n,).
        q0_rad: initial angles, rad; qd0_rad_per_s: initial velocities, rad/s.
    """

    def __init__(
        self,
        inertia_kg_m2: Sequence[float],
        damping_nms_per_rad: Sequence[float] | None = None,
        *,
        q0_rad: Sequence[float] | None = None,
        qd0_rad_per_s: Sequence[float] | None = None,
    ) -> None:
        n = len(inertia_kg_m2)
        self._j = np.asarray(inertia_kg_m2, dtype=np.float64)
        if np.any(~np.isfinite(self._j)) or np.any(self._j <= 0):
            raise ValueError(f"inertias must be positive, got {inertia_kg_m2}")
        self._b = np.asarray(damping_nms_per_rad or [0.0] * n, dtype=np.float64)
        self.q_rad = np.asarray(q0_rad or [0.0] * n, dtype=np.float64)
        self.qd_rad_per_s = np.asarray(qd0_rad_per_s or [0.0] * n, dtype=np.float64)
        if not self._b.shape == self.q_rad.shape == self.qd_rad_per_s.shape == (n,):
            raise ValueError("all per-joint arguments need the same length")

    def motor_state(self) -> tuple[FloatArray, FloatArray]:
        """Current (q_rad, qd_rad_per_s), shape (n,)."""
        return self.q_rad.copy(), self.qd_rad_per_s.copy()

    def step(self, tau_nm: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Advance ``dt_s`` seconds under ``tau_nm`` (N·m, shape (n,)); returns (q, q̇)."""
        qdd = (tau_nm - self._b * self.qd_rad_per_s) / self._j
        self.qd_rad_per_s = self.qd_rad_per_s + qdd * dt_s
        self.q_rad = self.q_rad + self.qd_rad_per_s * dt_s
        return self.q_rad.copy(), self.qd_rad_per_s.copy()


@dataclass
class MotorState:
    """Physical output-shaft state of one motor, written by the group from the plant.

    Attributes:
        q_rad: output-shaft angle, rad (physical; the twin reports q − zero offset).
        qd_rad_per_s: output-shaft velocity, rad/s.
        tau_nm: torque applied during the last sub-step, N·m (reported in replies).
    """

    q_rad: float = 0.0
    qd_rad_per_s: float = 0.0
    tau_nm: float = 0.0


@dataclass(frozen=True)
class TwinConfig:
    """Static behaviour of one simulated motor.

    Attributes:
        motor_id: CAN ID (commands on this arbitration ID; ``data[0]`` of replies).
        model: scaling ranges the *firmware* uses (make it differ from the driver's to test a
            mismatched table).
        codec: firmware layout variant name.
        reply_dlc: 8 (newer firmware: temperature and error bytes) or 6 (older).
        reply_arbitration_id: ``"motor_id"`` or ``"zero"`` (both exist in the field).
        can_timeout_s: firmware CAN watchdog, s; 0 disables it (as delivered).
        zeroing_silence_s: how long the motor stays silent after "set zero", s.
        ambient_c: ambient and initial temperature, °C.
        heating_c_per_nm2_s: temperature rise rate per squared torque, °C/(N·m)²/s (a stand-in
            for I²R losses, torque ∝ current).
        cooling_time_constant_s: thermal time constant towards ambient, s.
        seed: seed of the fault-injection random generator (deterministic drops).
    """

    motor_id: int = 1
    model: MotorModel = field(default_factory=lambda: motor_model("AK70-10"))
    codec: str = "mit_v1"
    reply_dlc: Literal[6, 8] = 8
    reply_arbitration_id: Literal["motor_id", "zero"] = "motor_id"
    can_timeout_s: float = 0.0
    zeroing_silence_s: float = 1.2
    ambient_c: float = 25.0
    heating_c_per_nm2_s: float = 0.005
    cooling_time_constant_s: float = 300.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.motor_id <= 0xFF:
            raise ValueError(f"motor_id must be in 1…255, got {self.motor_id}")
        if self.codec not in CODECS:
            raise ValueError(f"unknown codec variant {self.codec!r}")
        if self.can_timeout_s < 0 or self.zeroing_silence_s < 0:
            raise ValueError("timeouts must be ≥ 0")
        if self.cooling_time_constant_s <= 0:
            raise ValueError("cooling_time_constant_s must be positive")


@dataclass
class FaultInjection:
    """Faults a test turns on at run time (mutable; set fields on ``twin.faults``).

    Attributes:
        drop_probability: probability of dropping each reply (seeded generator).
        drop_next: drop the next N replies (counts down).
        reply_delay_s: delay every reply by this long, s (late replies).
        error_code: error byte in DLC-8 replies (0 none; see ``MotorError``).
        silent: reply to nothing at all (the motor still obeys commands).
        temperature_c: force the reported temperature, °C (``None``: the thermal model).
        reply_length: truncate (or zero-pad) replies to this many bytes (malformed frames).
    """

    drop_probability: float = 0.0
    drop_next: int = 0
    reply_delay_s: float = 0.0
    error_code: int = 0
    silent: bool = False
    temperature_c: float | None = None
    reply_length: int | None = None


@dataclass(frozen=True)
class ScheduledReply:
    """A reply the twin wants on the bus at ``due_s`` (twin's clock, s)."""

    due_s: float
    frame: RawFrame


class FirmwareTwin:
    """One simulated AK-series motor's firmware (pure: frames and times in, frames out)."""

    def __init__(self, config: TwinConfig | None = None) -> None:
        self.config = config or TwinConfig()
        self._codec: MitCodec = CODECS[self.config.codec]
        self._rng = np.random.default_rng(self.config.seed)
        self.state = MotorState()
        self.faults = FaultInjection()
        self.in_motor_mode = False
        self.command: CommandValues = _ZERO_COMMAND
        self.zero_offset_rad = 0.0
        self.temperature_c = self.config.ambient_c
        self.watchdog_tripped = False
        self.frames_received = 0
        self._last_frame_s: float | None = None
        self._silent_until_s = -math.inf

    @property
    def motor_id(self) -> int:
        """The motor's CAN ID."""
        return self.config.motor_id

    @property
    def p_rad(self) -> float:
        """Reported position p = q − zero offset, rad."""
        return self.state.q_rad - self.zero_offset_rad

    # ------------------------------------------------------------------ frames

    def accepts(self, frame: RawFrame) -> bool:
        """Whether the frame is addressed to this motor (standard data frame, our ID, DLC 8)."""
        return (
            frame.arbitration_id == self.motor_id
            and not frame.is_extended_id
            and not frame.is_error_frame
            and not frame.is_remote_frame
            and len(frame.data) == 8
        )

    def receive(self, data: bytes, now_s: float) -> ScheduledReply | None:
        """Handle one 8-byte frame addressed to this motor at time ``now_s`` (s).

        Returns the reply to put on the bus (possibly delayed), or ``None`` if it is dropped,
        silenced, or the motor is writing flash after "set zero".
        """
        self.frames_received += 1
        self._last_frame_s = now_s
        if now_s < self._silent_until_s:  # writing flash after "set zero": deaf and mute
            return None
        self._apply(data, now_s)
        if now_s < self._silent_until_s:  # this frame was "set zero": no reply either
            return None
        return self._reply(now_s)

    def _apply(self, data: bytes, now_s: float) -> None:
        kind = self._codec.classify(data)
        if kind is SpecialFrame.ENTER_MOTOR_MODE:
            if not self.in_motor_mode:
                self.command = _ZERO_COMMAND
            self.in_motor_mode = True
            self.watchdog_tripped = False
        elif kind is SpecialFrame.EXIT_MOTOR_MODE:
            self.in_motor_mode = False
            self.command = _ZERO_COMMAND
        elif kind is SpecialFrame.SET_ZERO:
            self.zero_offset_rad = self.state.q_rad
            self._silent_until_s = now_s + self.config.zeroing_silence_s
        elif kind is None:
            try:
                cmd = self._codec.decode_command(self.config.model, data)
            except CodecError as exc:  # e.g. an unknown FF…xx frame: ignored, still answered
                _log.debug("motor %d ignored frame %s: %s", self.motor_id, data.hex(), exc)
                return
            if self.in_motor_mode:  # commands outside motor mode are ignored, as in firmware
                self.command = cmd
                self.watchdog_tripped = False

    def _reply(self, now_s: float) -> ScheduledReply | None:
        f = self.faults
        if f.silent:
            return None
        if f.drop_next > 0:
            f.drop_next -= 1
            return None
        if f.drop_probability > 0 and self._rng.random() < f.drop_probability:
            return None
        cfg = self.config
        temp: float | None = None
        err: int | None = None
        if cfg.reply_dlc == 8:
            temp, err = self.reported_temperature_c(), f.error_code
        data = self._codec.encode_reply(
            cfg.model,
            motor_id=self.motor_id,
            p_rad=self.p_rad,
            v_rad_per_s=self.state.qd_rad_per_s,
            tau_nm=self.state.tau_nm,
            temperature_c=temp,
            error_code=err,
        )
        arb = self.motor_id if cfg.reply_arbitration_id == "motor_id" else 0
        if f.reply_length is not None:
            data = data[: f.reply_length].ljust(f.reply_length, b"\x00")
        return ScheduledReply(now_s + f.reply_delay_s, RawFrame(arb, data))

    def reported_temperature_c(self) -> float:
        """The temperature the next reply carries, °C."""
        forced = self.faults.temperature_c
        return self.temperature_c if forced is None else forced

    # ------------------------------------------------------------------ physics

    def check_watchdog(self, now_s: float) -> None:
        """Firmware CAN timeout: go limp (zero command) after ``can_timeout_s`` without frames."""
        timeout = self.config.can_timeout_s
        if timeout <= 0 or self._last_frame_s is None or self.watchdog_tripped:
            return
        if now_s - self._last_frame_s > timeout:
            self.command = _ZERO_COMMAND
            self.watchdog_tripped = True
            _log.debug("motor %d CAN timeout after %.3f s: limp", self.motor_id, timeout)

    def commanded_torque(self, q_rad: float, qd_rad_per_s: float) -> float:
        """Torque the firmware applies at physical shaft angle q (rad) and velocity (rad/s), N·m.

        τ = Kp(p_des − p) + Kd(v_des − v) + t_ff with p = q − zero offset, saturated to the
        model's torque range; 0 outside motor mode.
        """
        if not self.in_motor_mode:
            return 0.0
        c = self.command
        p = q_rad - self.zero_offset_rad
        tau = (
            c.kp_nm_per_rad * (c.p_des_rad - p)
            + c.kd_nms_per_rad * (c.v_des_rad_per_s - qd_rad_per_s)
            + c.t_ff_nm
        )
        rng = self.config.model.t_nm
        return min(max(tau, rng.min_value), rng.max_value)

    def advance_thermal(self, tau_nm: float, dt_s: float) -> None:
        """dT/dt = heating·τ² − (T − T_ambient)/time_constant, explicit Euler over ``dt_s``."""
        cfg = self.config
        d_temp = (
            cfg.heating_c_per_nm2_s * tau_nm * tau_nm
            - (self.temperature_c - cfg.ambient_c) / cfg.cooling_time_constant_s
        )
        self.temperature_c += d_temp * dt_s


def _gains(c: CommandValues) -> tuple[float, float, float, float, float]:
    return c.kp_nm_per_rad, c.p_des_rad, c.kd_nms_per_rad, c.v_des_rad_per_s, c.t_ff_nm


def _thermal(cfg: TwinConfig) -> tuple[float, float, float]:
    return cfg.heating_c_per_nm2_s, cfg.ambient_c, cfg.cooling_time_constant_s


class FirmwareTwinGroup:
    """The twins of one bus, their virtual-bus connection and the plant they drive.

    Args:
        twins: the motors, unique IDs; their order is the plant's joint order.
        channel: virtual-bus channel (the driver's ``BusConfig.channel``).
        plant: the mechanics; default :class:`InertiaPlant` with 0.01 kg·m² per joint.
        physics_dt_s: physics sub-step, s (≤ 1e-4 s: the firmware renders its law at ≥ 10 kHz).
        clock: monotonic clock for real-time mode, s.
        port: an already opened frame port instead of opening ``channel`` (tests).
        hot_path: render the law through a :class:`PairLawPlant`'s hot path when the plant has
            one; False forces the per-sub-step reference path (benchmarks, equivalence tests).
    """

    def __init__(
        self,
        twins: Sequence[FirmwareTwin],
        *,
        channel: str = "vcan-rehab",
        plant: Plant | None = None,
        physics_dt_s: float = 1e-4,
        clock: Callable[[], float] = time.monotonic,
        port: FramePort | None = None,
        hot_path: bool = True,
    ) -> None:
        ids = [t.motor_id for t in twins]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"need one or more twins with unique IDs, got {ids}")
        if not 0 < physics_dt_s <= 1e-4:
            raise ValueError(f"physics_dt_s must be in (0, 1e-4] s, got {physics_dt_s}")
        self._twins = list(twins)
        self._by_id: Mapping[int, FirmwareTwin] = {t.motor_id: t for t in twins}
        self._plant: Plant = plant or InertiaPlant([0.01] * len(ids))
        inner = self._plant.plant if isinstance(self._plant, MotorStatePlantAdapter) else None
        hot = inner if inner is not None else self._plant
        self._pair_plant = hot if len(ids) == 2 and isinstance(hot, PairLawPlant) else None
        self.hot_path = hot_path
        """Use the plant's hot path when it has one (False: the per-sub-step reference path)."""
        initial = getattr(self._plant, "motor_state", None)
        if callable(initial):  # start the twins where the plant is, not at 0
            q0, qd0 = initial()
            for i, twin in enumerate(self._twins):
                twin.state.q_rad, twin.state.qd_rad_per_s = float(q0[i]), float(qd0[i])
        self._dt_s = physics_dt_s
        self._clock = clock
        self._port = port or FramePort.open(BusConfig(interface="virtual", channel=channel))
        self._pending: list[tuple[float, int, RawFrame]] = []  # heap of (due_s, seq, frame)
        self._seq = 0
        self.lock = threading.RLock()
        """Held while frames are handled or physics advances; take it to read twins coherently."""
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.thread_error: BaseException | None = None
        self.sim_time_s = 0.0

    @property
    def pending_replies(self) -> int:
        """Replies scheduled (delayed) but not yet on the bus."""
        with self.lock:
            return len(self._pending)

    @property
    def twins(self) -> Mapping[int, FirmwareTwin]:
        """The twins, by motor ID."""
        return self._by_id

    # ------------------------------------------------------------------ explicit stepping

    def poll(self, now_s: float, *, timeout_s: float = 0.0) -> int:
        """Handle every frame on the bus (waiting up to ``timeout_s`` s for the first) and send
        the replies due by ``now_s``. Returns the number of frames handled.
        """
        handled = 0
        frame = self._port.recv(timeout_s)
        while frame is not None:
            with self.lock:
                handled += self._dispatch(frame, now_s)
            frame = self._port.recv(0.0)
        self.flush_replies(now_s)
        return handled

    def handle(self, frame: RawFrame, now_s: float) -> None:
        """Hand one frame to the twins (bypassing the bus) and send due replies."""
        with self.lock:
            self._dispatch(frame, now_s)
        self.flush_replies(now_s)

    def flush_replies(self, now_s: float) -> None:
        """Send the replies due by ``now_s``."""
        with self.lock:  # held while sending, so pending_replies counts replies in flight
            while self._pending and self._pending[0][0] <= now_s:
                _, _, frame = heapq.heappop(self._pending)
                try:
                    self._port.send(frame)
                except BusIOError as exc:
                    _log.warning("twin reply not sent: %s", exc)

    def advance(self, duration_s: float, *, now_s: float | None = None) -> None:
        """Advance physics by ``duration_s`` seconds in sub-steps of ``physics_dt_s``.

        Each sub-step: every twin's PD law at the current state → plant.step → new state;
        thermal models advance; watchdogs are checked at ``now_s`` (default: sim time). With a
        :class:`PairLawPlant` the sub-steps run inside the plant's hot path, with the same
        arithmetic.
        """
        n = max(round(duration_s / self._dt_s), 0)  # callers pass multiples of the sub-step
        with self.lock:
            if self.hot_path and self._pair_plant is not None and n > 0:
                self._advance_pair(self._pair_plant, n)
            else:
                for _ in range(n):
                    self._substep()
            for twin in self._twins:
                twin.check_watchdog(self.sim_time_s if now_s is None else now_s)

    def _substep(self) -> None:
        dt = self._dt_s
        tau = np.array(
            [t.commanded_torque(t.state.q_rad, t.state.qd_rad_per_s) for t in self._twins],
            dtype=np.float64,
        )
        q, qd = self._plant.step(tau, dt)
        for i, twin in enumerate(self._twins):
            twin.state.q_rad = float(q[i])
            twin.state.qd_rad_per_s = float(qd[i])
            twin.state.tau_nm = float(tau[i])
            twin.advance_thermal(float(tau[i]), dt)
        self.sim_time_s += dt

    def _advance_pair(self, plant: PairLawPlant, n: int) -> None:
        """``n`` × :meth:`_substep` for two twins, the firmware law run by ``plant``'s hot path.

        Commands, offsets and modes cannot change during an advance (the lock is held), so each
        twin's law is read once; the closure repeats :meth:`FirmwareTwin.commanded_torque` and
        :meth:`FirmwareTwin.advance_thermal` operation by operation (the same rounding). The law
        reads the shaft state from the plant, which the twins' copies equal unless the plant
        was moved alone.
        """
        dt = self._dt_s
        first, second = self._twins
        on1, on2 = first.in_motor_mode, second.in_motor_mode
        c1, c2 = first.command, second.command
        kp1, pd1, kd1, vd1, ff1 = _gains(c1)
        kp2, pd2, kd2, vd2, ff2 = _gains(c2)
        off1, off2 = first.zero_offset_rad, second.zero_offset_rad
        lo1, hi1 = first.config.model.t_nm.min_value, first.config.model.t_nm.max_value
        lo2, hi2 = second.config.model.t_nm.min_value, second.config.model.t_nm.max_value
        heat1, amb1, tc1 = _thermal(first.config)
        heat2, amb2, tc2 = _thermal(second.config)
        temp1, temp2 = first.temperature_c, second.temperature_c
        tau1 = tau2 = 0.0
        calls = 0

        def law(q1: float, q2: float, qd1: float, qd2: float) -> tuple[float, float]:
            nonlocal tau1, tau2, temp1, temp2, calls
            # min(max(tau, lo), hi) as comparisons (the same value, NaN included; no calls)
            if on1:
                tau1 = kp1 * (pd1 - (q1 - off1)) + kd1 * (vd1 - qd1) + ff1
                tau1 = lo1 if tau1 < lo1 else hi1 if tau1 > hi1 else tau1
            if on2:
                tau2 = kp2 * (pd2 - (q2 - off2)) + kd2 * (vd2 - qd2) + ff2
                tau2 = lo2 if tau2 < lo2 else hi2 if tau2 > hi2 else tau2
            temp1 += (heat1 * tau1 * tau1 - (temp1 - amb1) / tc1) * dt
            temp2 += (heat2 * tau2 * tau2 - (temp2 - amb2) / tc2) * dt
            calls += 1
            return tau1, tau2

        try:
            q1, q2, qd1, qd2 = plant.advance(law, steps=n, dt_s=dt)
            first.state.q_rad, first.state.qd_rad_per_s = q1, qd1
            second.state.q_rad, second.state.qd_rad_per_s = q2, qd2
        finally:  # on a plant error, keep what the completed sub-steps did to the firmware
            if calls:
                first.state.tau_nm, second.state.tau_nm = tau1, tau2
            first.temperature_c, second.temperature_c = temp1, temp2
            for _ in range(calls):  # summed as by _substep (same rounding of sim time)
                self.sim_time_s += dt

    def _dispatch(self, frame: RawFrame, now_s: float) -> int:
        twin = self._by_id.get(frame.arbitration_id)
        if twin is None or not twin.accepts(frame):
            return 0
        reply = twin.receive(frame.data, now_s)
        if reply is not None:
            heapq.heappush(self._pending, (reply.due_s, self._seq, reply.frame))
            self._seq += 1
        return 1

    # ------------------------------------------------------------------ real time

    def start(self) -> None:
        """Run in a daemon thread: read the bus, reply, and advance physics by wall clock."""
        if self._thread is not None:
            raise RuntimeError("twin group already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="firmware-twin", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread (if running) and wait for it."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout_s)
            if thread.is_alive():
                _log.warning("firmware twin thread did not stop within %.1f s", timeout_s)

    def close(self) -> None:
        """Stop and disconnect from the bus."""
        self.stop()
        self._port.close()

    def __enter__(self) -> FirmwareTwinGroup:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _run(self) -> None:
        max_catch_up_s = 0.02  # if the thread was starved, let sim time slip rather than spin
        offset_s = self._clock() - self.sim_time_s  # wall clock − sim time
        try:
            while not self._stop.is_set():
                now = self._clock()
                wait = 5e-4
                if self._pending:
                    wait = min(wait, max(self._pending[0][0] - now, 0.0))
                frame = self._port.recv(wait)
                now = self._clock()
                behind_s = now - offset_s - self.sim_time_s
                if behind_s > max_catch_up_s:
                    offset_s += behind_s - max_catch_up_s
                    behind_s = max_catch_up_s
                self.advance(math.floor(behind_s / self._dt_s) * self._dt_s, now_s=now)
                with self.lock:
                    while frame is not None:
                        self._dispatch(frame, now)
                        frame = self._port.recv(0.0)
                self.flush_replies(self._clock())
        except BaseException as exc:  # noqa: BLE001 - never die silently: record it for the test / owner
            self.thread_error = exc
            _log.exception("firmware twin thread stopped by an error")

    # ------------------------------------------------------------------ conveniences

    def reset_faults(self) -> None:
        """Clear every twin's injected faults."""
        with self.lock:
            for twin in self._twins:
                twin.faults = FaultInjection()

    def set_faults(self, motor_id: int, **changes: object) -> None:
        """Replace some :class:`FaultInjection` fields of one twin, e.g. ``silent=True``."""
        with self.lock:
            twin = self._by_id[motor_id]
            twin.faults = dataclasses.replace(twin.faults, **changes)  # type: ignore[arg-type]
