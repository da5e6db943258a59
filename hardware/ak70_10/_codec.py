"""Layer: protocol codec (pure, no I/O). Frames of the AK-series MIT-mode protocol.

Command (host → motor, DLC 8), five big-endian fields:
``[p15:8][p7:0][v11:4][v3:0|kp11:8][kp7:0][kd11:4][kd3:0|t11:8][t7:0]``
(p 16 bit, v/kp/kd/t 12 bit). Reply (motor → host) after every received frame:
``[id][p15:8][p7:0][v11:4][v3:0|t11:8][t7:0]`` (DLC 6) plus ``[temperature °C][error code]``
(DLC 8). Special frames: ``FF×7 FC`` enter motor mode, ``FD`` exit, ``FE`` set zero.

A firmware layout is a *variant*: an object in :data:`CODECS` selected by name, so a new layout
is a new entry. ``mit_v1`` is the only one today.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Protocol

from hardware.ak70_10._errors import MalformedFrameError, NonFiniteValueError
from hardware.ak70_10._models import MotorModel, Range

__all__ = [
    "CODECS",
    "COMMAND_FIELDS",
    "DEFAULT_CODEC",
    "ERROR_DESCRIPTIONS",
    "CommandValues",
    "EncodedCommand",
    "MitCodec",
    "MitV1Codec",
    "MotorError",
    "MotorReply",
    "SpecialFrame",
    "codec",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_reply",
    "special_frame",
]

_P_BITS: Final = 16
_V_BITS: Final = 12
_K_BITS: Final = 12
_T_BITS: Final = 12
_P_TOP: Final = (1 << _P_BITS) - 1
_V_TOP: Final = (1 << _V_BITS) - 1
_K_TOP: Final = (1 << _K_BITS) - 1
_T_TOP: Final = (1 << _T_BITS) - 1
_SPECIAL_PREFIX: Final = b"\xff" * 7
_NO_CLAMPS: Final[frozenset[str]] = frozenset()

COMMAND_FIELDS: Final = (
    "p_des_rad",
    "v_des_rad_per_s",
    "kp_nm_per_rad",
    "kd_nms_per_rad",
    "t_ff_nm",
)
"""Names of the five command fields, as used in :attr:`EncodedCommand.clamped`."""


class SpecialFrame(enum.Enum):
    """The special 8-byte frames; the value is the last byte (the first seven are ``FF``)."""

    ENTER_MOTOR_MODE = 0xFC
    EXIT_MOTOR_MODE = 0xFD
    SET_ZERO = 0xFE

    @property
    def data(self) -> bytes:
        """The frame's 8 data bytes."""
        return b"\xff" * 7 + bytes([self.value])


class MotorError(enum.IntEnum):
    """Error codes of the DLC-8 reply's last byte (table *unverified* for our units)."""

    NONE = 0
    OVER_TEMPERATURE = 1
    OVER_CURRENT = 2
    OVER_VOLTAGE = 3
    UNDER_VOLTAGE = 4
    ENCODER_FAULT = 5
    PHASE_IMBALANCE = 6


ERROR_DESCRIPTIONS: Mapping[int, str] = MappingProxyType(
    {
        0: "no error",
        1: "over-temperature",
        2: "over-current",
        3: "over-voltage",
        4: "under-voltage",
        5: "encoder fault",
        6: "phase imbalance",
    }
)
"""Human-readable text of each known error code."""


@dataclass(frozen=True)
class EncodedCommand:
    """An encoded command frame and what the encoder had to change.

    Attributes:
        data: the 8 data bytes.
        clamped: names (from :data:`COMMAND_FIELDS`) of fields limited to the model's range; the
            safety layer above should have prevented every one of them.
        alias_avoided: the fields encoded to ``FF×7 xx`` (a special frame); p was lowered by one
            code (≈0.4 mrad) so the frame cannot be read as enter/exit/zero.
    """

    data: bytes
    clamped: frozenset[str]
    alias_avoided: bool = False


@dataclass(frozen=True)
class CommandValues:
    """A decoded command frame (values as the firmware sees them, after quantisation)."""

    p_des_rad: float
    v_des_rad_per_s: float
    kp_nm_per_rad: float
    kd_nms_per_rad: float
    t_ff_nm: float


@dataclass(frozen=True)
class MotorReply:
    """A decoded reply frame.

    Attributes:
        motor_id: byte 0, the replying motor's CAN ID.
        p_rad: output-shaft position, rad.
        v_rad_per_s: output-shaft velocity, rad/s.
        tau_nm: measured torque, N·m.
        temperature_c: driver temperature, °C (``None`` for a DLC-6 reply).
        error: error code; a :class:`MotorError` when known, the raw int otherwise, ``None`` for a
            DLC-6 reply (older firmware reports none).
    """

    motor_id: int
    p_rad: float
    v_rad_per_s: float
    tau_nm: float
    temperature_c: float | None
    error: MotorError | int | None


class MitCodec(Protocol):
    """What a firmware layout variant provides (see :class:`MitV1Codec`)."""

    name: str

    def encode_command(
        self,
        model: MotorModel,
        *,
        p_des_rad: float,
        v_des_rad_per_s: float,
        kp_nm_per_rad: float,
        kd_nms_per_rad: float,
        t_ff_nm: float,
    ) -> EncodedCommand: ...

    def decode_command(self, model: MotorModel, data: bytes) -> CommandValues: ...

    def encode_reply(
        self,
        model: MotorModel,
        *,
        motor_id: int,
        p_rad: float,
        v_rad_per_s: float,
        tau_nm: float,
        temperature_c: float | None = None,
        error_code: int | None = None,
    ) -> bytes: ...

    def decode_reply(self, model: MotorModel, data: bytes) -> MotorReply: ...

    def special_frame(self, kind: SpecialFrame) -> bytes: ...

    def classify(self, data: bytes) -> SpecialFrame | None: ...


def _error_from_code(code: int) -> MotorError | int:
    try:
        return MotorError(code)
    except ValueError:
        return code


class MitV1Codec:
    """The classic mini-cheetah MIT layout on 11-bit IDs (AK firmware before V3)."""

    name: str = "mit_v1"

    def encode_command(
        self,
        model: MotorModel,
        *,
        p_des_rad: float,
        v_des_rad_per_s: float,
        kp_nm_per_rad: float,
        kd_nms_per_rad: float,
        t_ff_nm: float,
    ) -> EncodedCommand:
        """Clamp, scale and pack one command.

        Raises:
            NonFiniteValueError: (a ``ValueError``) any input is NaN or infinite.
        """
        values = (p_des_rad, v_des_rad_per_s, kp_nm_per_rad, kd_nms_per_rad, t_ff_nm)
        if not all(map(math.isfinite, values)):
            bad = [n for n, x in zip(COMMAND_FIELDS, values, strict=True) if not math.isfinite(x)]
            raise NonFiniteValueError(f"non-finite command field(s) {bad}: not encoded")
        p, cp = _code(p_des_rad, model.p_rad, _P_TOP)
        v, cv = _code(v_des_rad_per_s, model.v_rad_per_s, _V_TOP)
        kp, ckp = _code(kp_nm_per_rad, model.kp_nm_per_rad, _K_TOP)
        kd, ckd = _code(kd_nms_per_rad, model.kd_nms_per_rad, _K_TOP)
        t, ct = _code(t_ff_nm, model.t_nm, _T_TOP)
        clamped = _NO_CLAMPS
        if cp or cv or ckp or ckd or ct:
            flags = (cp, cv, ckp, ckd, ct)
            clamped = frozenset(n for n, c in zip(COMMAND_FIELDS, flags, strict=True) if c)
        data = _pack_command(p, v, kp, kd, t)
        alias = data[:7] == _SPECIAL_PREFIX
        if alias:
            data = _pack_command(p - 1, v, kp, kd, t)
        return EncodedCommand(data=data, clamped=clamped, alias_avoided=alias)

    def decode_command(self, model: MotorModel, data: bytes) -> CommandValues:
        """Unpack a command frame (the firmware's view; used by the twin and bus monitors).

        Raises:
            MalformedFrameError: not 8 bytes, or a special frame.
        """
        if len(data) != 8:
            raise MalformedFrameError(f"command frame needs 8 bytes, got {len(data)}")
        if self.classify(data) is not None:
            raise MalformedFrameError(f"{bytes(data).hex(' ')} is a special frame, not a command")
        p = (data[0] << 8) | data[1]
        v = (data[2] << 4) | (data[3] >> 4)
        kp = ((data[3] & 0x0F) << 8) | data[4]
        kd = (data[5] << 4) | (data[6] >> 4)
        t = ((data[6] & 0x0F) << 8) | data[7]
        return CommandValues(
            p_des_rad=_value(p, model.p_rad, _P_TOP),
            v_des_rad_per_s=_value(v, model.v_rad_per_s, _V_TOP),
            kp_nm_per_rad=_value(kp, model.kp_nm_per_rad, _K_TOP),
            kd_nms_per_rad=_value(kd, model.kd_nms_per_rad, _K_TOP),
            t_ff_nm=_value(t, model.t_nm, _T_TOP),
        )

    def encode_reply(
        self,
        model: MotorModel,
        *,
        motor_id: int,
        p_rad: float,
        v_rad_per_s: float,
        tau_nm: float,
        temperature_c: float | None = None,
        error_code: int | None = None,
    ) -> bytes:
        """Pack a reply (the firmware side; used by the twin). Values are clamped to range.

        ``temperature_c`` and ``error_code`` both given → DLC 8, both ``None`` → DLC 6.

        Raises:
            ValueError: motor_id or error_code not a byte, only one of the DLC-8 fields given,
                or a non-finite value.
        """
        if not 0 <= motor_id <= 0xFF:
            raise ValueError(f"motor_id must fit in a byte, got {motor_id}")
        if (temperature_c is None) != (error_code is None):
            raise ValueError("give both temperature_c and error_code (DLC 8) or neither (DLC 6)")
        for name, x in (("p_rad", p_rad), ("v_rad_per_s", v_rad_per_s), ("tau_nm", tau_nm)):
            if not math.isfinite(x):
                raise NonFiniteValueError(f"{name} must be finite, got {x!r}")
        p = _code(p_rad, model.p_rad, _P_TOP)[0]
        v = _code(v_rad_per_s, model.v_rad_per_s, _V_TOP)[0]
        t = _code(tau_nm, model.t_nm, _T_TOP)[0]
        data = bytes((motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0x0F) << 4) | (t >> 8), t & 0xFF))
        if temperature_c is None or error_code is None:
            return data
        if not math.isfinite(temperature_c):
            raise NonFiniteValueError(f"temperature_c must be finite, got {temperature_c!r}")
        if not 0 <= error_code <= 0xFF:
            raise ValueError(f"error_code must fit in a byte, got {error_code}")
        temp_byte = min(max(round(temperature_c), 0), 0xFF)
        return data + bytes((temp_byte, error_code))

    def decode_reply(self, model: MotorModel, data: bytes) -> MotorReply:
        """Unpack a DLC-6 or DLC-8 reply.

        Raises:
            MalformedFrameError: length other than 6 or 8.
        """
        n = len(data)
        if n != 6 and n != 8:
            raise MalformedFrameError(
                f"reply frame needs 6 or 8 bytes, got {len(data)}: {bytes(data).hex(' ')}"
            )
        p = (data[1] << 8) | data[2]
        v = (data[3] << 4) | (data[4] >> 4)
        t = ((data[4] & 0x0F) << 8) | data[5]
        return MotorReply(
            motor_id=data[0],
            p_rad=_value(p, model.p_rad, _P_TOP),
            v_rad_per_s=_value(v, model.v_rad_per_s, _V_TOP),
            tau_nm=_value(t, model.t_nm, _T_TOP),
            temperature_c=float(data[6]) if n == 8 else None,
            error=_error_from_code(data[7]) if n == 8 else None,
        )

    def special_frame(self, kind: SpecialFrame) -> bytes:
        """The data bytes of a special frame."""
        return kind.data

    def classify(self, data: bytes) -> SpecialFrame | None:
        """Which special frame ``data`` is, or ``None`` for anything else."""
        if len(data) != 8 or data[:7] != _SPECIAL_PREFIX:
            return None
        try:
            return SpecialFrame(data[7])
        except ValueError:
            return None


# Per frame, on the control loop's path: ``clamp`` + ``float_to_uint`` and ``uint_to_float`` of
# ``_scaling`` without their argument checks (the callers' values are finite and in range), the
# same arithmetic in the same order (``tests/hardware/test_ak70_10_codec.py`` holds them to it).
def _code(x: float, rng: Range, top: int) -> tuple[int, bool]:
    """``(float_to_uint(clamp(x, rng)[0], rng, bits), clamped)`` for a finite ``x``."""
    lo, hi = rng.min_value, rng.max_value
    clamped = x < lo or x > hi
    if clamped:
        x = lo if x < lo else hi
    return min(max(int((x - lo) * top / (hi - lo)), 0), top), clamped


def _value(u: int, rng: Range, top: int) -> float:
    """``uint_to_float(u, rng, bits)`` for a ``u`` that fits (unpacked from its bit field)."""
    return u * (rng.max_value - rng.min_value) / top + rng.min_value


def _pack_command(p: int, v: int, kp: int, kd: int, t: int) -> bytes:
    return bytes(
        (
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0x0F) << 4) | (kp >> 8),
            kp & 0xFF,
            kd >> 4,
            ((kd & 0x0F) << 4) | (t >> 8),
            t & 0xFF,
        )
    )


CODECS: Mapping[str, MitCodec] = MappingProxyType({MitV1Codec.name: MitV1Codec()})
"""Registry of firmware layout variants, by name."""

DEFAULT_CODEC: Final = "mit_v1"


def codec(name: str = DEFAULT_CODEC) -> MitCodec:
    """The codec variant ``name``.

    Raises:
        KeyError: unknown variant.
    """
    try:
        return CODECS[name]
    except KeyError:
        raise KeyError(f"unknown codec variant {name!r}; known: {sorted(CODECS)}") from None


def encode_command(
    model: MotorModel,
    *,
    p_des_rad: float,
    v_des_rad_per_s: float,
    kp_nm_per_rad: float,
    kd_nms_per_rad: float,
    t_ff_nm: float,
) -> EncodedCommand:
    """:meth:`MitV1Codec.encode_command` of the default variant."""
    return CODECS[DEFAULT_CODEC].encode_command(
        model,
        p_des_rad=p_des_rad,
        v_des_rad_per_s=v_des_rad_per_s,
        kp_nm_per_rad=kp_nm_per_rad,
        kd_nms_per_rad=kd_nms_per_rad,
        t_ff_nm=t_ff_nm,
    )


def decode_command(model: MotorModel, data: bytes) -> CommandValues:
    """:meth:`MitV1Codec.decode_command` of the default variant."""
    return CODECS[DEFAULT_CODEC].decode_command(model, data)


def encode_reply(
    model: MotorModel,
    *,
    motor_id: int,
    p_rad: float,
    v_rad_per_s: float,
    tau_nm: float,
    temperature_c: float | None = None,
    error_code: int | None = None,
) -> bytes:
    """:meth:`MitV1Codec.encode_reply` of the default variant."""
    return CODECS[DEFAULT_CODEC].encode_reply(
        model,
        motor_id=motor_id,
        p_rad=p_rad,
        v_rad_per_s=v_rad_per_s,
        tau_nm=tau_nm,
        temperature_c=temperature_c,
        error_code=error_code,
    )


def decode_reply(model: MotorModel, data: bytes) -> MotorReply:
    """:meth:`MitV1Codec.decode_reply` of the default variant."""
    return CODECS[DEFAULT_CODEC].decode_reply(model, data)


def special_frame(kind: SpecialFrame) -> bytes:
    """The data bytes of a special frame (same in every variant so far)."""
    return kind.data
