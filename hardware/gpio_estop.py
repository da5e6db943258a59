"""Layer: hardware driver. The device's e-stop button on a Raspberry Pi GPIO line, through
gpiozero: the only module that imports gpiozero.

The button is a **normally-closed** contact (SAFETY.md rule 7): the circuit is closed while the
button is released, and opens when it is pressed *or when a wire breaks*, so a broken wire
stops the arm as a press does. A single contact cannot tell the two apart.

Wiring (:class:`Wiring`): the contact between the GPIO line and ground with a pull-up (closed
reads low, pressed or broken reads high; the default), or between the line and 3.3 V with a
pull-down (closed reads high, pressed or broken reads low). The pull resistor is the Pi's own
(``internal_pull``) or one fitted on the board. gpiozero's device here stands for "the e-stop
circuit is closed": it is *active* while the button is released.

:class:`GpioEStopInput` never blocks: :meth:`~GpioEStopInput.circuit_open` reads the line's
level now (a register read through the pin factory), and the opening edges gpiozero reports on
its own thread set a flag that :meth:`~GpioEStopInput.take_opening` reads and clears, so a
press shorter than the reader's period is not missed either. Debouncing is the caller's
(:mod:`backend.control.device_estop`): a press acts at once, a release counts only once it
has held; gpiozero's ``bounce_time`` is left off, because it drops every edge for a while
after one (a press right after a bounce would reach the reader only through the level).

gpiozero errors never leave this module: they become :class:`EStopInputError`.
"""

from __future__ import annotations

import enum
import logging
import threading
from typing import Any

__all__ = ["EStopInputError", "GpioEStopInput", "Wiring"]

_log = logging.getLogger(__name__)


class EStopInputError(RuntimeError):
    """The e-stop input cannot be opened or read (no pin factory, a pin in use, …)."""


class Wiring(enum.StrEnum):
    """How the normally-closed contact is wired (see the module docstring)."""

    NC_TO_GROUND = "nc_to_ground"
    """Between the GPIO line and ground, with a pull-up: released reads low."""
    NC_TO_3V3 = "nc_to_3v3"
    """Between the GPIO line and 3.3 V, with a pull-down: released reads high."""


class GpioEStopInput:
    """One normally-closed e-stop contact on a GPIO line.

    Args:
        pin_bcm: the GPIO number (BCM numbering, as on the Pi's pinout: GPIO17 is 17).
        wiring: how the contact is wired.
        internal_pull: use the Pi's own pull resistor (True) or one fitted on the board.
        pin_factory: a gpiozero pin factory; None: gpiozero's default (``Device.pin_factory``
            when set, else the first that loads: lgpio, RPi.GPIO, pigpio, native; the
            ``GPIOZERO_PIN_FACTORY`` environment variable names one).

    Raises:
        EStopInputError: no pin factory can be created (not a Pi, no GPIO library, no access
            to /dev/gpiochip*), the pin does not exist or is in use.
    """

    def __init__(
        self,
        pin_bcm: int,
        *,
        wiring: Wiring = Wiring.NC_TO_GROUND,
        internal_pull: bool = True,
        pin_factory: Any = None,
    ) -> None:
        from gpiozero import DigitalInputDevice, GPIOZeroError

        self.pin_bcm = pin_bcm
        self.wiring = wiring
        closed_high = wiring is Wiring.NC_TO_3V3
        pull_up: bool | None
        active_state: bool | None
        if internal_pull:
            # gpiozero: pull_up=True → active when low (closed to ground); False → active high.
            pull_up, active_state = (not closed_high), None
        else:
            pull_up, active_state = None, closed_high
        self._opened = threading.Event()
        try:
            self._device = DigitalInputDevice(
                pin_bcm,
                pull_up=pull_up,
                active_state=active_state,
                bounce_time=None,
                pin_factory=pin_factory,
            )
        except (GPIOZeroError, ImportError, OSError, RuntimeError, ValueError) as exc:
            raise EStopInputError(
                f"the e-stop input on GPIO {pin_bcm} cannot be opened: {exc} ({type(exc).__name__})"
            ) from exc
        self._device.when_deactivated = self._on_opening

    def _on_opening(self) -> None:
        """gpiozero's thread: the circuit opened (pressed, or a wire broke)."""
        self._opened.set()

    @property
    def factory_name(self) -> str:
        """The pin factory's class name (``LGPIOFactory``, ``MockFactory``, …)."""
        return type(self._device.pin_factory).__name__

    @property
    def is_mock(self) -> bool:
        """The pins are gpiozero's mock pins (tests), not the Pi's."""
        from gpiozero.pins.mock import MockFactory

        return isinstance(self._device.pin_factory, MockFactory)

    def circuit_open(self) -> bool:
        """The contact is open now: pressed, or a wire is broken.

        Raises:
            EStopInputError: the line cannot be read.
        """
        try:
            return not bool(self._device.value)
        except Exception as exc:  # gpiozero's errors, wrapped once at the driver boundary
            raise EStopInputError(f"the e-stop input on GPIO {self.pin_bcm}: {exc}") from exc

    def take_opening(self) -> bool:
        """Whether the circuit opened since the last call (an edge on gpiozero's thread)."""
        if not self._opened.is_set():
            return False
        self._opened.clear()
        return True

    def close(self) -> None:
        """Release the pin (never raises)."""
        try:
            self._device.close()
        except Exception:  # noqa: BLE001 - shutdown path: log and go on
            _log.exception("closing the e-stop input on GPIO %d failed", self.pin_bcm)
