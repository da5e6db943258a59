"""Layer: hardware driver. Exceptions of the CAN motor driver (python-can errors wrapped once).

The driver reports run-time trouble (missed replies, transmit failures, error frames, motor
errors) as :class:`hardware.can_driver.Fault` *values*; these exceptions are for the few things a
caller must not continue past: the bus could not be opened, or the driver was misused.
"""

from __future__ import annotations

__all__ = ["BusClosedError", "BusIOError", "BusOpenError", "CanDriverError"]


class CanDriverError(Exception):
    """Base class of every exception the CAN driver raises."""


class BusOpenError(CanDriverError):
    """The CAN interface could not be opened (wraps the python-can or OS error as ``__cause__``)."""


class BusClosedError(CanDriverError):
    """The driver was used after :meth:`hardware.can_driver.MotorBus.close`."""


class BusIOError(CanDriverError):
    """A raw send or receive failed (:class:`hardware.can_driver.FramePort` only; the motor
    driver reports these as faults instead)."""
