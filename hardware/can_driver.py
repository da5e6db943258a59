"""Layer: hardware driver. AK-series motors over CAN: the only module that imports python-can.

One :class:`MotorBus` owns one python-can bus and N motors (normally 2). Each
:meth:`MotorBus.cycle` sends every motor's command frame, then reads replies in the calling
thread (``bus.recv(timeout)``, no Notifier, no reader thread) until every motor has answered or
the deadline passes (replies already received by then still count: a host preempted past the
deadline does not miss them). Replies are matched on ``data[0]`` (the motor ID), never on "the next
frame"; the reply's arbitration ID may be 0 or the motor ID.

Run-time trouble is returned as :class:`Fault` values in the :class:`CycleResult`, never raised:
missed replies (after a configured number of consecutive misses), motor error codes,
over-temperature, transmit/receive failures, error frames / bus-off, undecodable replies,
non-finite commands. Latching faults and going to the safe state is the control process's job;
the driver's part is :meth:`MotorBus.safe_state`, one code path that never raises.

python-can exceptions never leave this module: opening failures become
:class:`hardware.can_errors.BusOpenError`, operation failures become faults.

Never stream commands with python-can's ``send_periodic``: a kernel-side periodic sender keeps
commanding the motors after this program hangs.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Final

import can

from hardware.ak70_10 import (
    CODECS,
    ERROR_DESCRIPTIONS,
    CodecError,
    MitCodec,
    MotorError,
    MotorModel,
    MotorReply,
    SpecialFrame,
    motor_model,
)
from hardware.can_errors import BusClosedError, BusIOError, BusOpenError

__all__ = [
    "BusConfig",
    "ClampRecord",
    "CycleResult",
    "DriverSettings",
    "Fault",
    "FaultKind",
    "FramePort",
    "MotorBus",
    "MotorCommand",
    "MotorConfig",
    "MotorStatus",
    "RawFrame",
    "open_bus",
]

_log = logging.getLogger(__name__)

# SocketCAN error-frame class bit for "bus off" (linux/can/error.h CAN_ERR_BUSOFF).
_CAN_ERR_BUSOFF: Final = 0x040


# ---------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class BusConfig:
    """Which python-can interface to open. Passed in; nothing is read from env vars or files.

    Attributes:
        interface: python-can interface name: ``"virtual"`` (simulator), ``"socketcan"`` (Pi),
            ``"pcan"``, ...
        channel: interface channel, e.g. ``"can0"``; for ``"virtual"`` any name shared with the
            simulator.
        bitrate: bit rate, bit/s (SocketCAN takes it from ``ip link`` instead).
    """

    interface: str = "virtual"
    channel: str = "vcan-rehab"
    bitrate: int = 1_000_000

    def __post_init__(self) -> None:
        if not self.interface:
            raise ValueError("interface must be a python-can interface name")
        if self.bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {self.bitrate}")


@dataclass(frozen=True)
class MotorConfig:
    """One motor on the bus.

    Attributes:
        motor_id: CAN ID of the motor (1…255: it is also the reply's ``data[0]``; 0 is the
            reply arbitration ID of some firmware).
        model: scaling ranges; give the unit's real torque range (see ``motor_model``).
        codec: name of the firmware layout variant in ``hardware.ak70_10.CODECS``.
        name: joint name for messages, e.g. ``"shoulder"``.
    """

    motor_id: int
    model: MotorModel = field(default_factory=lambda: motor_model("AK70-10"))
    codec: str = "mit_v1"
    name: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.motor_id <= 0xFF:
            raise ValueError(f"motor_id must be in 1…255, got {self.motor_id}")
        if self.codec not in CODECS:
            raise ValueError(f"unknown codec variant {self.codec!r}; known: {sorted(CODECS)}")

    @property
    def label(self) -> str:
        """``"motor 1 (shoulder)"``: how messages name this motor."""
        return f"motor {self.motor_id}" + (f" ({self.name})" if self.name else "")


@dataclass(frozen=True)
class DriverSettings:
    """Timing and fault thresholds of the driver.

    Attributes:
        reply_timeout_s: deadline after the last send for all replies of one exchange, s
            (replies already received when it passes still count: no waiting after it).
        miss_threshold: consecutive missed replies of one motor that make a MISSED_REPLIES fault.
        over_temperature_c: reply temperature at or above which OVER_TEMPERATURE is reported, °C.
        send_timeout_s: timeout of one ``bus.send``, s.
    """

    reply_timeout_s: float = 0.003
    miss_threshold: int = 3
    over_temperature_c: float = 70.0
    send_timeout_s: float = 0.002

    def __post_init__(self) -> None:
        if not (math.isfinite(self.reply_timeout_s) and self.reply_timeout_s > 0):
            raise ValueError(f"reply_timeout_s must be positive, got {self.reply_timeout_s}")
        if self.miss_threshold < 1:
            raise ValueError(f"miss_threshold must be ≥ 1, got {self.miss_threshold}")
        if not math.isfinite(self.over_temperature_c):
            raise ValueError("over_temperature_c must be finite")
        if not (math.isfinite(self.send_timeout_s) and self.send_timeout_s > 0):
            raise ValueError(f"send_timeout_s must be positive, got {self.send_timeout_s}")


@dataclass(frozen=True)
class MotorCommand:
    """One MIT-mode command (output-shaft units).

    τ = kp·(p_des − p) + kd·(v_des − v) + t_ff is rendered by the motor firmware.
    A non-finite field is never sent: the driver sends the zero command instead and reports an
    INVALID_COMMAND fault.
    """

    p_des_rad: float = 0.0
    v_des_rad_per_s: float = 0.0
    kp_nm_per_rad: float = 0.0
    kd_nms_per_rad: float = 0.0
    t_ff_nm: float = 0.0

    @classmethod
    def zero(cls) -> MotorCommand:
        """All gains and torque zero: the motor is limp (the safe state's command)."""
        return cls()

    def is_finite(self) -> bool:
        """Whether every field is a finite number."""
        isfinite = math.isfinite  # field by field: dataclasses.astuple deep-copies (per cycle)
        return (
            isfinite(self.p_des_rad)
            and isfinite(self.v_des_rad_per_s)
            and isfinite(self.kp_nm_per_rad)
            and isfinite(self.kd_nms_per_rad)
            and isfinite(self.t_ff_nm)
        )


# ---------------------------------------------------------------------------------- results


class FaultKind(enum.Enum):
    """What went wrong (see :class:`Fault`)."""

    MISSED_REPLIES = "missed_replies"
    MOTOR_ERROR = "motor_error"
    OVER_TEMPERATURE = "over_temperature"
    TRANSMIT_FAILURE = "transmit_failure"
    RECEIVE_FAILURE = "receive_failure"
    ERROR_FRAME = "error_frame"
    BUS_OFF = "bus_off"
    DECODE_ERROR = "decode_error"
    INVALID_COMMAND = "invalid_command"


@dataclass(frozen=True)
class Fault:
    """A fault observed during one exchange.

    Attributes:
        kind: the fault class.
        motor_id: the motor concerned, ``None`` for bus-wide faults.
        t_monotonic_s: when it was observed, on the driver's monotonic clock, s.
        message: human-readable detail.
    """

    kind: FaultKind
    motor_id: int | None
    t_monotonic_s: float
    message: str


@dataclass(frozen=True)
class ClampRecord:
    """The codec limited these fields of one motor's command (the safety layer should have)."""

    motor_id: int
    fields: frozenset[str]


@dataclass(frozen=True)
class MotorStatus:
    """Freshness of one motor after an exchange.

    Attributes:
        motor_id: CAN ID.
        last_reply: the most recent decoded reply (this or an earlier cycle), or ``None``.
        last_reply_monotonic_s: when it was received, driver's monotonic clock, s.
        consecutive_misses: exchanges in a row without a reply from this motor.
    """

    motor_id: int
    last_reply: MotorReply | None
    last_reply_monotonic_s: float | None
    consecutive_misses: int

    def age_s(self, now_monotonic_s: float) -> float:
        """Time since the last reply, s (``inf`` if none ever came)."""
        if self.last_reply_monotonic_s is None:
            return math.inf
        return now_monotonic_s - self.last_reply_monotonic_s


@dataclass(frozen=True)
class CycleResult:
    """Outcome of one exchange (one cycle, or one lifecycle step).

    Attributes:
        started_monotonic_s: before the first send, s.
        finished_monotonic_s: after the last receive, s.
        sampled_monotonic_s: when the replies' state was sampled, s: right after the last frame
            was sent (a motor answers with its state on receiving its frame, within ~0.2 ms
            at 1 Mbit/s); ``started_monotonic_s`` when nothing was sent. The receive side is
            not a sample time: waiting for the replies can take milliseconds longer on a busy
            machine, and stamping the state with it gave jittered, wrong velocities.
        replies: this exchange's fresh replies, by motor ID (missing ⇒ no reply this time).
        status: freshness of every motor, by motor ID.
        faults: faults observed, in order.
        clamps: command fields the codec had to clamp.
        late_frames: replies left over from earlier exchanges, discarded before sending.
        addressed: the motor IDs a frame was meant for in this exchange.
    """

    started_monotonic_s: float
    finished_monotonic_s: float
    sampled_monotonic_s: float
    replies: Mapping[int, MotorReply]
    status: Mapping[int, MotorStatus]
    faults: tuple[Fault, ...]
    clamps: tuple[ClampRecord, ...]
    late_frames: int = 0
    addressed: frozenset[int] = frozenset()

    @property
    def all_replied(self) -> bool:
        """Whether every addressed motor answered in this exchange."""
        return self.addressed <= self.replies.keys()

    @property
    def ok(self) -> bool:
        """Every motor answered, no fault and no clamp."""
        return self.all_replied and not self.faults and not self.clamps


# ---------------------------------------------------------------------------------- bus


class _Frame(can.Message):
    """A ``can.Message`` that is cheap to deep-copy; everything else is python-can's.

    python-can's virtual bus deep-copies every frame once per receiver, and
    ``Message.__deepcopy__`` copies the ``bytearray`` data through the generic ``copy``
    machinery (about two thirds of the copy's cost). This copy is a plain ``can.Message``,
    equal field by field, with its own data buffer. Other interfaces never copy a frame.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        return can.Message(
            timestamp=self.timestamp,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended_id,
            is_remote_frame=self.is_remote_frame,
            is_error_frame=self.is_error_frame,
            channel=copy.deepcopy(self.channel, memo),
            dlc=self.dlc,
            data=bytearray(self.data),
            is_fd=self.is_fd,
            is_rx=self.is_rx,
            bitrate_switch=self.bitrate_switch,
            error_state_indicator=self.error_state_indicator,
        )


def open_bus(config: BusConfig) -> can.BusABC:
    """Open the python-can bus described by ``config`` (python-can's own config files and
    ``CAN_*`` environment variables are ignored).

    Raises:
        BusOpenError: the interface is unknown or cannot be opened.
    """
    try:
        return can.Bus(
            channel=config.channel,
            interface=config.interface,
            bitrate=config.bitrate,
            ignore_config=True,
        )
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        # NotImplementedError: python-can's answer to an unknown interface name
        raise BusOpenError(
            f"cannot open CAN interface {config.interface!r} channel {config.channel!r}: {exc}"
        ) from exc


class MotorBus:
    """N motors on one CAN bus, commanded in lock-step cycles.

    Not thread-safe: call it from the control thread only.

    Args:
        bus: an open python-can bus (see :func:`open_bus` or :meth:`open`); the MotorBus owns it
            and shuts it down on :meth:`close`.
        motors: the motors, unique IDs.
        settings: timing and thresholds.
        clock: monotonic clock, s (injectable for tests).
    """

    def __init__(
        self,
        bus: can.BusABC,
        motors: Sequence[MotorConfig],
        *,
        settings: DriverSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not motors:
            raise ValueError("at least one motor is needed")
        ids = [m.motor_id for m in motors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"motor IDs must be unique, got {ids}")
        self._bus = bus
        self._motors: Mapping[int, MotorConfig] = MappingProxyType({m.motor_id: m for m in motors})
        self._codecs: Mapping[int, MitCodec] = {m.motor_id: CODECS[m.codec] for m in motors}
        self._settings = settings or DriverSettings()
        self._clock = clock
        self._closed = False
        self._status: dict[int, MotorStatus] = {
            i: MotorStatus(i, None, None, 0) for i in self._motors
        }
        self._reply_ids = frozenset({0, *self._motors})

    @classmethod
    def open(
        cls,
        bus_config: BusConfig,
        motors: Sequence[MotorConfig],
        *,
        settings: DriverSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> MotorBus:
        """Open the bus and build the driver.

        Raises:
            BusOpenError: the interface cannot be opened.
        """
        return cls(open_bus(bus_config), motors, settings=settings, clock=clock)

    # ------------------------------------------------------------------ properties

    @property
    def motor_ids(self) -> tuple[int, ...]:
        """The motors' CAN IDs, in configuration order."""
        return tuple(self._motors)

    @property
    def motors(self) -> Mapping[int, MotorConfig]:
        """The motor configurations, by ID."""
        return self._motors

    @property
    def settings(self) -> DriverSettings:
        """The driver settings."""
        return self._settings

    def status(self) -> Mapping[int, MotorStatus]:
        """Freshness of every motor, by ID, after the latest exchange."""
        return MappingProxyType(dict(self._status))

    # ------------------------------------------------------------------ commands

    def cycle(self, commands: Mapping[int, MotorCommand]) -> CycleResult:
        """Send one command to every motor and collect the replies.

        A command with a NaN or infinite field is never encoded: that motor gets the zero
        command (limp) and the result carries an INVALID_COMMAND fault. Out-of-range fields are
        clamped by the codec and listed in ``result.clamps``.

        Args:
            commands: one command per configured motor ID (no more, no fewer).

        Raises:
            ValueError: ``commands`` does not name exactly the configured motors.
            BusClosedError: after :meth:`close`.
        """
        if set(commands) != set(self._motors):
            raise ValueError(
                f"commands must name motors {sorted(self._motors)}, got {sorted(commands)}"
            )
        now = self._clock()
        faults: list[Fault] = []
        clamps: list[ClampRecord] = []
        frames: dict[int, bytes] = {}
        for motor_id, cfg in self._motors.items():
            cmd = commands[motor_id]
            if not cmd.is_finite():
                faults.append(
                    Fault(
                        FaultKind.INVALID_COMMAND,
                        motor_id,
                        now,
                        f"{cfg.label}: non-finite command {cmd}; sent the zero command instead",
                    )
                )
                cmd = MotorCommand.zero()
            enc = self._codecs[motor_id].encode_command(
                cfg.model,
                p_des_rad=cmd.p_des_rad,
                v_des_rad_per_s=cmd.v_des_rad_per_s,
                kp_nm_per_rad=cmd.kp_nm_per_rad,
                kd_nms_per_rad=cmd.kd_nms_per_rad,
                t_ff_nm=cmd.t_ff_nm,
            )
            if enc.clamped:
                clamps.append(ClampRecord(motor_id, enc.clamped))
            frames[motor_id] = enc.data
        return self._exchange(frames, faults, clamps)

    def zero_command(self) -> CycleResult:
        """One cycle of the zero command (all gains and torque 0) to every motor."""
        return self.cycle({i: MotorCommand.zero() for i in self._motors})

    def send_special(
        self, kind: SpecialFrame, motor_ids: Iterable[int] | None = None
    ) -> CycleResult:
        """Send a special frame to some motors (all by default) and collect their replies.

        Motors not addressed are not expected to reply and their miss counters are unchanged.
        ``SET_ZERO`` writes flash: use ``hardware.commissioning``, never this, for it.

        Raises:
            ValueError: an unknown motor ID.
            BusClosedError: after :meth:`close`.
        """
        ids = list(self._motors) if motor_ids is None else list(motor_ids)
        unknown = set(ids) - set(self._motors)
        if unknown:
            raise ValueError(f"unknown motor IDs {sorted(unknown)}")
        frames = {i: self._codecs[i].special_frame(kind) for i in ids}
        return self._exchange(frames, [], [])

    # ------------------------------------------------------------------ lifecycle

    def enable(self) -> CycleResult:
        """Zero command → enter motor mode → zero command, for every motor.

        The zero command first avoids the "initial kick"; the one after makes sure the motors
        hold zero gains until the control loop sends its first command. If the first exchange
        reports any fault (or a motor did not answer), motor mode is *not* entered and that
        exchange's result is returned. Never zeroes the encoder (see ``hardware.commissioning``).
        """
        first = self.zero_command()
        if first.faults or not first.all_replied:
            _log.warning("enable aborted before entering motor mode: %s", first.faults)
            return first
        entered = self.send_special(SpecialFrame.ENTER_MOTOR_MODE)
        return _merge(first, entered, self.zero_command())

    def safe_state(self) -> CycleResult:
        """Zero gains and torque to every motor, then exit motor mode. Never raises.

        The one code path to the safe state; :meth:`disable` is the same. The exit frame is sent
        even if the zero command failed. After :meth:`close` it returns a result with
        TRANSMIT_FAILURE faults instead of raising.
        """
        if self._closed:
            now = self._clock()
            return CycleResult(
                now,
                now,
                now,
                {},
                self.status(),
                tuple(
                    Fault(FaultKind.TRANSMIT_FAILURE, i, now, "safe_state on a closed bus")
                    for i in self._motors
                ),
                (),
                addressed=frozenset(self._motors),
            )
        zero = self.zero_command()
        exited = self.send_special(SpecialFrame.EXIT_MOTOR_MODE)
        return _merge(zero, exited)

    def disable(self) -> CycleResult:
        """Zero command → exit motor mode (the same code path as :meth:`safe_state`)."""
        return self.safe_state()

    def close(self) -> None:
        """Shut the bus down. Does *not* send anything: call :meth:`safe_state` first."""
        if not self._closed:
            self._closed = True
            try:
                self._bus.shutdown()
            except (can.CanError, OSError) as exc:
                _log.warning("error while shutting the CAN bus down: %s", exc)

    def __enter__(self) -> MotorBus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _exchange(
        self, frames: Mapping[int, bytes], faults: list[Fault], clamps: list[ClampRecord]
    ) -> CycleResult:
        if self._closed:
            raise BusClosedError("MotorBus used after close()")
        started = self._clock()
        late = self._drain(faults)
        sampled = started
        expected: set[int] = set()
        for motor_id, data in frames.items():
            msg = _Frame(arbitration_id=motor_id, data=data, is_extended_id=False)
            try:
                self._bus.send(msg, timeout=self._settings.send_timeout_s)
            except (can.CanError, OSError) as exc:
                faults.append(
                    Fault(
                        FaultKind.TRANSMIT_FAILURE,
                        motor_id,
                        self._clock(),
                        f"{self._motors[motor_id].label}: send failed: {exc}",
                    )
                )
            else:
                expected.add(motor_id)
                sampled = self._clock()
        replies, receipt = self._collect(expected, faults)
        finished = self._clock()
        self._update_status(frames.keys(), replies, receipt, faults, finished)
        self._check_bus_state(faults, finished)
        return CycleResult(
            started_monotonic_s=started,
            finished_monotonic_s=finished,
            sampled_monotonic_s=sampled,
            replies=MappingProxyType(replies),
            status=self.status(),
            faults=tuple(faults),
            clamps=tuple(clamps),
            late_frames=late,
            addressed=frozenset(frames),
        )

    def _recv(self, timeout_s: float, faults: list[Fault]) -> tuple[can.Message | None, bool]:
        """``(frame or None on timeout, False if the receive itself failed)``."""
        try:
            msg: can.Message | None = self._bus.recv(timeout=timeout_s)
        except (can.CanError, OSError) as exc:
            faults.append(
                Fault(FaultKind.RECEIVE_FAILURE, None, self._clock(), f"receive failed: {exc}")
            )
            return None, False
        return msg, True

    def _drain(self, faults: list[Fault]) -> int:
        """Discard frames that arrived between exchanges (late replies); keep error frames."""
        late = 0
        while True:
            msg, _ = self._recv(0.0, faults)
            if msg is None:
                break
            if msg.is_error_frame:
                faults.append(self._error_frame_fault(msg))
            else:
                late += 1
        if late:
            _log.debug("discarded %d late frame(s)", late)
        return late

    def _collect(
        self, expected: set[int], faults: list[Fault]
    ) -> tuple[dict[int, MotorReply], dict[int, float]]:
        replies: dict[int, MotorReply] = {}
        receipt: dict[int, float] = {}
        deadline = self._clock() + self._settings.reply_timeout_s
        while expected - replies.keys():
            # Past the deadline, frames already received still count (without waiting): a
            # host preempted for longer than the timeout must not miss replies it holds.
            remaining = max(deadline - self._clock(), 0.0)
            msg, recv_ok = self._recv(remaining, faults)
            if not recv_ok:
                break
            if msg is None:
                if remaining == 0.0:
                    break
                continue
            now = self._clock()
            if msg.is_error_frame:
                faults.append(self._error_frame_fault(msg))
                continue
            if (
                msg.is_remote_frame
                or msg.is_extended_id
                or msg.arbitration_id not in self._reply_ids
            ):
                continue
            data = bytes(msg.data)
            if not data or data[0] not in expected:
                continue  # not a reply we are waiting for (another node, or a stale duplicate)
            motor_id = data[0]
            if motor_id in replies:
                continue  # a second reply in one exchange: keep the first
            cfg = self._motors[motor_id]
            try:
                replies[motor_id] = self._codecs[motor_id].decode_reply(cfg.model, data)
            except CodecError as exc:
                faults.append(Fault(FaultKind.DECODE_ERROR, motor_id, now, f"{cfg.label}: {exc}"))
                continue
            receipt[motor_id] = now
        return replies, receipt

    def _update_status(
        self,
        addressed: Iterable[int],
        replies: Mapping[int, MotorReply],
        receipt: Mapping[int, float],
        faults: list[Fault],
        now: float,
    ) -> None:
        s = self._settings
        for motor_id in addressed:
            old = self._status[motor_id]
            label = self._motors[motor_id].label
            reply = replies.get(motor_id)
            if reply is None:
                misses = old.consecutive_misses + 1
                self._status[motor_id] = dataclasses.replace(old, consecutive_misses=misses)
                if misses >= s.miss_threshold:
                    faults.append(
                        Fault(
                            FaultKind.MISSED_REPLIES,
                            motor_id,
                            now,
                            f"{label}: {misses} consecutive exchanges without a reply",
                        )
                    )
                continue
            self._status[motor_id] = MotorStatus(motor_id, reply, receipt[motor_id], 0)
            if reply.error is not None and reply.error != MotorError.NONE:
                code = int(reply.error)
                text = ERROR_DESCRIPTIONS.get(code, "unknown error code")
                faults.append(
                    Fault(
                        FaultKind.MOTOR_ERROR,
                        motor_id,
                        receipt[motor_id],
                        f"{label}: error code {code} ({text})",
                    )
                )
            if reply.temperature_c is not None and reply.temperature_c >= s.over_temperature_c:
                faults.append(
                    Fault(
                        FaultKind.OVER_TEMPERATURE,
                        motor_id,
                        receipt[motor_id],
                        f"{label}: {reply.temperature_c:.0f} °C ≥ {s.over_temperature_c:.0f} °C",
                    )
                )

    def _error_frame_fault(self, msg: can.Message) -> Fault:
        bus_off = bool(msg.arbitration_id & _CAN_ERR_BUSOFF)
        kind = FaultKind.BUS_OFF if bus_off else FaultKind.ERROR_FRAME
        detail = f"error frame id=0x{msg.arbitration_id:X} data={bytes(msg.data).hex(' ')}"
        return Fault(kind, None, self._clock(), detail)

    def _check_bus_state(self, faults: list[Fault], now: float) -> None:
        try:
            state = self._bus.state
        except (can.CanError, OSError, NotImplementedError):
            return
        if state is can.BusState.ERROR:
            faults.append(Fault(FaultKind.BUS_OFF, None, now, "bus state is ERROR (bus off)"))


@dataclass(frozen=True)
class RawFrame:
    """One CAN frame, without python-can types (for simulators and bus monitors).

    Attributes:
        arbitration_id: 11-bit (or 29-bit if ``is_extended_id``) identifier.
        data: 0–8 data bytes.
    """

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_error_frame: bool = False
    is_remote_frame: bool = False


class FramePort:
    """Raw frame access to one python-can bus: no motor logic, no matching.

    Lets the firmware twin and test bus monitors use the bus without importing python-can.

    Args:
        bus: an open python-can bus; the port owns it and shuts it down on :meth:`close`.
    """

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._closed = False

    @classmethod
    def open(cls, config: BusConfig) -> FramePort:
        """Open a bus for raw frames.

        Raises:
            BusOpenError: the interface cannot be opened.
        """
        return cls(open_bus(config))

    def send(self, frame: RawFrame, *, timeout_s: float | None = None) -> None:
        """Put one frame on the bus.

        Raises:
            BusIOError: the send failed (wraps the python-can error).
        """
        msg = _Frame(
            arbitration_id=frame.arbitration_id,
            data=frame.data,
            is_extended_id=frame.is_extended_id,
            is_error_frame=frame.is_error_frame,
            is_remote_frame=frame.is_remote_frame,
        )
        try:
            self._bus.send(msg, timeout=timeout_s)
        except (can.CanError, OSError) as exc:
            raise BusIOError(f"send failed: {exc}") from exc

    def recv(self, timeout_s: float) -> RawFrame | None:
        """The next frame, or ``None`` after ``timeout_s`` seconds without one.

        Raises:
            BusIOError: the receive failed (wraps the python-can error).
        """
        try:
            msg: can.Message | None = self._bus.recv(timeout=timeout_s)
        except (can.CanError, OSError) as exc:
            raise BusIOError(f"receive failed: {exc}") from exc
        if msg is None:
            return None
        return RawFrame(
            arbitration_id=msg.arbitration_id,
            data=bytes(msg.data),
            is_extended_id=msg.is_extended_id,
            is_error_frame=msg.is_error_frame,
            is_remote_frame=msg.is_remote_frame,
        )

    def close(self) -> None:
        """Shut the bus down (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._bus.shutdown()
            except (can.CanError, OSError) as exc:
                _log.warning("error while shutting the CAN bus down: %s", exc)

    def __enter__(self) -> FramePort:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _merge(*results: CycleResult) -> CycleResult:
    """One result for a sequence of exchanges: the last one's replies, everyone's faults."""
    last = results[-1]
    return CycleResult(
        started_monotonic_s=results[0].started_monotonic_s,
        finished_monotonic_s=last.finished_monotonic_s,
        sampled_monotonic_s=last.sampled_monotonic_s,
        replies=last.replies,
        status=last.status,
        faults=tuple(f for r in results for f in r.faults),
        clamps=tuple(c for r in results for c in r.clamps),
        late_frames=sum(r.late_frames for r in results),
        addressed=last.addressed,
    )
