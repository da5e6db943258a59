"""The real robot's commissioning file, validated (layer: backend app, settings edge).

The file (``REHAB_COMMISSIONING_FILE``; an example: ``hardware/pi/commissioning.example.json``,
the procedure: ``hardware/pi/README.md`` section 4) holds what commissioning measured on this
robot, in radians and SI:

- ``calibration``: exactly two joints (shoulder, elbow), each ``motor_id``, ``sign`` (+1/-1) and
  ``offset_rad`` (``name`` optional): see :class:`~backend.control.config.JointCalibration`;
- ``homing_reference_rad``: the homing reference pose (default: the zero pose);
- ``limits``: the clinic's limits for the control process, every field of
  :class:`~backend.control.config.SafetyLimits` (nothing defaults on the real arm);
- ``device_estop`` (optional): the e-stop button on the robot, a normally-closed contact on a
  GPIO line of the Pi: ``pin_bcm`` (the GPIO number, BCM numbering), ``wiring``
  (``nc_to_ground``, the default, with a pull-up, or ``nc_to_3v3`` with a pull-down),
  ``internal_pull`` (the Pi's own pull resistor, default true) and ``debounce_s`` (how long a
  release must hold, default 0.02 s; a press acts at once). Absent: there is no such button
  (the robot state says so). The pins the PiCAN2 Duo or the HAT EEPROM use are refused;
  see :class:`~backend.control.config.DeviceEStopConfig`;
- ``_comment``: free text, ignored.

:func:`read_commissioning` reads and checks it once, at start-up (the settings call it); any
other key, a missing one or a bad value is refused with a :class:`CommissioningError` that names
the field, what is wrong and the value found. The values then reach the control process as its
typed configs (:mod:`backend.app.robot_config`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

__all__ = [
    "RESERVED_PINS_BCM",
    "Commissioning",
    "CommissioningError",
    "DeviceEStopCommissioning",
    "JointCommissioning",
    "LimitsCommissioning",
    "read_commissioning",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
FinitePair = tuple[Finite, Finite]
PositivePair = tuple[Positive, Positive]


class CommissioningError(ValueError):
    """The commissioning file cannot be read or does not hold what it must."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JointCommissioning(_Strict):
    """One joint's calibration: ``q_rad = sign * p_motor_rad + offset_rad``."""

    motor_id: int = Field(ge=1, le=255)
    sign: Literal[1, -1]
    offset_rad: Finite
    name: str = ""


class LimitsCommissioning(_Strict):
    """The clinic's limits (per joint: joint 1, joint 2), checked by the control process."""

    tau_max_nm: PositivePair
    kp_max_nm_per_rad: PositivePair
    kd_max_nms_per_rad: PositivePair
    q_min_rad: FinitePair
    q_max_rad: FinitePair
    endpoint_speed_max_m_per_s: Positive
    force_max_n: Positive

    @model_validator(mode="after")
    def _walls_in_order(self) -> Self:
        for j in (0, 1):
            if not self.q_min_rad[j] < self.q_max_rad[j]:
                raise ValueError(
                    f"q_min_rad must be below q_max_rad for joint {j + 1}, got "
                    f"{self.q_min_rad[j]} and {self.q_max_rad[j]}"
                )
        return self


RESERVED_PINS_BCM: dict[int, str] = {
    0: "reserved for the HAT's identification EEPROM (ID_SD)",
    1: "reserved for the HAT's identification EEPROM (ID_SC)",
    7: "SPI0 CE1: the PiCAN2 Duo's second CAN controller",
    8: "SPI0 CE0: the PiCAN2 Duo's first CAN controller",
    9: "SPI0 MISO: the PiCAN2 Duo's CAN controllers",
    10: "SPI0 MOSI: the PiCAN2 Duo's CAN controllers",
    11: "SPI0 SCLK: the PiCAN2 Duo's CAN controllers",
    24: "the PiCAN2 Duo's interrupt line of can1 (config.txt: interrupt=24)",
    25: "the PiCAN2 Duo's interrupt line of can0 (config.txt: interrupt=25)",
}
"""GPIO lines (BCM) the robot's Pi already uses: never an e-stop input."""

_FIXED_PULL_UP_BCM = frozenset({2, 3})
"""GPIO 2 and 3 carry the Pi's fixed 1.8 kΩ pull-ups (I²C): they read high unless pulled low."""


class DeviceEStopCommissioning(_Strict):
    """The e-stop button on the robot: a normally-closed contact on a GPIO line
    (:class:`~backend.control.config.DeviceEStopConfig`)."""

    pin_bcm: Annotated[int, Field(strict=True)]
    wiring: Literal["nc_to_ground", "nc_to_3v3"] = "nc_to_ground"
    internal_pull: Annotated[bool, Field(strict=True)] = True
    debounce_s: Annotated[float, Field(ge=0.0, le=0.1, allow_inf_nan=False)] = 0.02

    @field_validator("pin_bcm")
    @classmethod
    def _free_gpio(cls, pin: int) -> int:
        if not 0 <= pin <= 27:
            raise ValueError(
                f"GPIO {pin} is not on the Pi's 40-pin header (GPIO 2…27, BCM numbering)"
            )
        used = RESERVED_PINS_BCM.get(pin)
        if used is not None:
            raise ValueError(f"GPIO {pin} is taken ({used}): wire the button to another, e.g. 17")
        return pin

    @model_validator(mode="after")
    def _pull_fits_the_pin(self) -> Self:
        if self.pin_bcm in _FIXED_PULL_UP_BCM and self.wiring == "nc_to_3v3":
            raise ValueError(
                f"GPIO {self.pin_bcm} has a fixed pull-up on the Pi, so a contact to 3.3 V "
                "could never read open: use wiring nc_to_ground, or another GPIO"
            )
        return self


class Commissioning(_Strict):
    """The commissioning file's content (see the module docstring)."""

    comment: str = Field(default="", alias="_comment")
    calibration: tuple[JointCommissioning, JointCommissioning]
    homing_reference_rad: FinitePair = (0.0, 0.0)
    limits: LimitsCommissioning
    device_estop: DeviceEStopCommissioning | None = None

    @field_validator("calibration")
    @classmethod
    def _two_motors(
        cls, joints: tuple[JointCommissioning, JointCommissioning]
    ) -> tuple[JointCommissioning, JointCommissioning]:
        if joints[0].motor_id == joints[1].motor_id:
            raise ValueError(
                f"the two joints need different motor IDs, both are {joints[0].motor_id}"
            )
        return joints


def read_commissioning(path: Path) -> Commissioning:
    """Read and check the commissioning file.

    Raises:
        CommissioningError: the file cannot be read, is not JSON, or a field is missing,
            unknown or wrong (the message names each such field and the value found).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CommissioningError(f"{path}: cannot be read ({exc})") from exc
    try:
        return Commissioning.model_validate_json(text)
    except ValidationError as exc:
        problems = "; ".join(_describe(e) for e in exc.errors(include_url=False))
        raise CommissioningError(f"{path}: {problems}") from exc


def _describe(error: ErrorDetails) -> str:
    """``limits.tau_max_nm[0]: Input should be greater than 0 (found -1.0)``."""
    if error["type"] == "json_invalid":
        return f"not valid JSON ({error['msg'].removeprefix('Invalid JSON: ')})"
    where = ""
    for part in error["loc"]:
        where += f"[{part}]" if isinstance(part, int) else f".{part}" if where else str(part)
    if error["type"] == "extra_forbidden":
        return f"{where}: unknown field (a typo?)"
    message = error["msg"].removeprefix("Value error, ")
    value = error.get("input")
    shown = error["type"] not in ("missing", "value_error") and not isinstance(value, dict)
    found = f" (found {value!r})" if shown else ""
    return f"{where or 'the file'}: {message}{found}"
