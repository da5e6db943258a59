"""Layer: hardware driver. Commissioning actions: explicit, rare, never part of an ordinary enable.

- :func:`set_zero_position` writes the motor's current position as its zero into **flash**; the
  motor is silent for about 1–1.5 s afterwards. Do it only on the commissioning jig, with the arm
  at the mechanical zero, never with a patient attached, and not more often than needed (flash
  wear).
- Homing (every power cycle, see ``SAFETY.md`` rule 3): after power-up the output angle is known
  only modulo one motor turn through the gearbox (2π/N, 36° at 10:1). Procedure:

  1. Motors limp (zero command; :meth:`MotorBus.enable` already sends one).
  2. The therapist/technician brings each joint to its homing reference (a pin or a marked
     pose) so that the true joint angle is ``q_reference_rad`` within ±π/N (±18° at 10:1).
  3. :func:`home_at_reference` reads the motors and computes, per motor, the offset
     (a whole number of output-side motor turns) that makes ``q = p_reported + offset`` match the
     reference; it fails if the reading is ambiguous (too close to ±π/N from the reference).
  4. The control process records the offsets and marks calibration as confirmed for this
     power cycle; no stiffness command before that.

- The firmware CAN-timeout watchdog is set with the vendor's configuration tool (not over this
  protocol); it is disabled (0) on many delivered units, so commissioning must set it (the
  reference firmware default is 25 ms) and check it with the motor on the bench.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from hardware.ak70_10 import SpecialFrame
from hardware.can_driver import CycleResult, MotorBus

__all__ = [
    "HomingResult",
    "home_at_reference",
    "homing_offset_rad",
    "set_zero_position",
    "wait_until_responsive",
]

_log = logging.getLogger(__name__)


def set_zero_position(bus: MotorBus, motor_id: int, *, confirm_writes_flash: bool) -> CycleResult:
    """Send "set zero" (``FF…FE``) to one motor: its current position becomes p = 0.

    This writes flash; the motor stays silent for about 1–1.5 s (its reply is missed, so the
    result normally has no reply for it). Follow with :func:`wait_until_responsive`.

    Raises:
        ValueError: ``confirm_writes_flash`` is not ``True``, or an unknown motor.
    """
    if confirm_writes_flash is not True:
        raise ValueError("set_zero_position writes flash: pass confirm_writes_flash=True")
    _log.warning("motor %d: writing the zero position to flash (silent ~1.5 s)", motor_id)
    return bus.send_special(SpecialFrame.SET_ZERO, [motor_id])


def wait_until_responsive(
    bus: MotorBus,
    *,
    timeout_s: float = 3.0,
    clock: Callable[[], float] = time.monotonic,
) -> CycleResult:
    """Send zero commands to every motor until all reply or ``timeout_s`` passes.

    Returns the last exchange; check ``result.all_replied``.
    """
    deadline = clock() + timeout_s
    result = bus.zero_command()
    while not result.all_replied and clock() < deadline:
        result = bus.zero_command()
    return result


def homing_offset_rad(
    p_measured_rad: float, q_reference_rad: float, gear_ratio: float, *, margin: float = 0.25
) -> float:
    """Offset (a whole number of 2π/N turns, rad) such that q = p_measured + offset ≈ q_reference.

    Args:
        p_measured_rad: position the motor reports at the reference, rad.
        q_reference_rad: true joint angle at the reference, rad.
        gear_ratio: N (10 for the AK70-10).
        margin: fraction of a half-turn that must separate the reading from the ambiguous
            point (0.25: the residual must be within ±0.75·π/N).

    Raises:
        ValueError: non-finite input, or the reading is too close to half a turn from the
            reference to be resolved safely.
    """
    if not all(math.isfinite(x) for x in (p_measured_rad, q_reference_rad, gear_ratio)):
        raise ValueError("homing inputs must be finite")
    if gear_ratio <= 0:
        raise ValueError(f"gear_ratio must be positive, got {gear_ratio}")
    turn_rad = 2.0 * math.pi / gear_ratio
    k = round((q_reference_rad - p_measured_rad) / turn_rad)
    offset = k * turn_rad
    residual = p_measured_rad + offset - q_reference_rad
    if abs(residual) > (1.0 - margin) * turn_rad / 2.0:
        raise ValueError(
            f"homing ambiguous: residual {residual:+.3f} rad against a half-turn of "
            f"{turn_rad / 2:.3f} rad; bring the joint closer to its reference"
        )
    return offset


@dataclass(frozen=True)
class HomingResult:
    """Offsets found by :func:`home_at_reference`.

    Attributes:
        offsets_rad: per motor ID, rad; joint angle q = p_reported + offset.
        residuals_rad: per motor ID, p_reported + offset − q_reference, rad.
    """

    offsets_rad: Mapping[int, float]
    residuals_rad: Mapping[int, float]


def home_at_reference(
    bus: MotorBus, q_reference_rad: Mapping[int, float], *, margin: float = 0.25
) -> HomingResult:
    """Read every motor once (zero command) with the joints at their references.

    Raises:
        ValueError: a motor did not reply, a fault was reported, or a reading is ambiguous.
    """
    result = bus.zero_command()
    if result.faults or not result.all_replied:
        raise ValueError(f"homing needs a clean reading of every motor; got {result.faults}")
    offsets: dict[int, float] = {}
    residuals: dict[int, float] = {}
    for motor_id, q_ref in q_reference_rad.items():
        p = result.replies[motor_id].p_rad
        gear = bus.motors[motor_id].model.gear_ratio
        offsets[motor_id] = homing_offset_rad(p, q_ref, gear, margin=margin)
        residuals[motor_id] = p + offsets[motor_id] - q_ref
    return HomingResult(offsets, residuals)
