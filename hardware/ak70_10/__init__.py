"""Layer: protocol codec (pure, no I/O, no python-can). AK-series (AK70-10 …) MIT-mode frames.

Public surface: the model range tables (:data:`MOTOR_MODELS`, :func:`motor_model`), the codec
variants (:data:`CODECS`, :func:`codec`) and the default variant's functions
(:func:`encode_command`, :func:`decode_reply`, ...). Units: rad, rad/s, N·m, N·m/rad, N·m·s/rad.
"""

from hardware.ak70_10._codec import (
    CODECS,
    COMMAND_FIELDS,
    DEFAULT_CODEC,
    ERROR_DESCRIPTIONS,
    CommandValues,
    EncodedCommand,
    MitCodec,
    MitV1Codec,
    MotorError,
    MotorReply,
    SpecialFrame,
    codec,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    special_frame,
)
from hardware.ak70_10._errors import CodecError, MalformedFrameError, NonFiniteValueError
from hardware.ak70_10._models import MOTOR_MODELS, MotorModel, Range, motor_model
from hardware.ak70_10._scaling import clamp, float_to_uint, quantum, uint_to_float

__all__ = [
    "CODECS",
    "COMMAND_FIELDS",
    "DEFAULT_CODEC",
    "ERROR_DESCRIPTIONS",
    "MOTOR_MODELS",
    "CodecError",
    "CommandValues",
    "EncodedCommand",
    "MalformedFrameError",
    "MitCodec",
    "MitV1Codec",
    "MotorError",
    "MotorModel",
    "MotorReply",
    "NonFiniteValueError",
    "Range",
    "SpecialFrame",
    "clamp",
    "codec",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_reply",
    "float_to_uint",
    "motor_model",
    "quantum",
    "special_frame",
    "uint_to_float",
]
