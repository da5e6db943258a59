"""The validation rig's instruments, as interfaces (layer: hardware, rig; no I/O here).

The paper's rig (Section IV, Figs. 6-8): the arm's endpoint is joined through a vertical pin
bearing to a six-axis force/torque sensor, which sits on the carriage of a stepper-driven ball
screw. Two instruments, two small interfaces:

- :class:`LinearActuator` — the ball-screw carriage. Positions are metres along the screw from
  its zero (set where the carriage is when the arm is at the reference pose). ``move_to`` starts
  a move and returns at once; ``moving`` says whether it is still under way, ``position_m``
  where the carriage is (``stop`` halts it). Non-blocking on purpose: the arm's control loop
  must keep running at its rate while the carriage moves.
- :class:`ForceTorqueSensor` — one reading of the sensor, in the sensor frame (what the arm
  applies **to the sensor**; see :mod:`hardware.sim.ft_sensor` for the sign).

Implementations: :mod:`hardware.rig.serial_actuator` (TB6600 + Arduino over a serial line),
:mod:`hardware.rig.ati_netft` (ATI Net F/T over UDP), :mod:`hardware.rig.ati_daq` and
:mod:`hardware.rig.ati_gamma` (an ATI transducer on an NI DAQ card), :mod:`hardware.rig.sim`
(the simulated rig).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "ActuatorFaultError",
    "ForceTorqueSensor",
    "HardwareDriverMissingError",
    "LinearActuator",
    "RigError",
    "RigProtocolError",
    "RigWrench",
]


class RigError(RuntimeError):
    """Base class of the rig instruments' run-time errors."""


class RigProtocolError(RigError):
    """An instrument answered something its protocol does not allow (or nothing in time)."""


class ActuatorFaultError(RigError):
    """The linear actuator reported a fault (limit switch, out-of-range target, ...)."""


class HardwareDriverMissingError(RigError, NotImplementedError):
    """A real instrument needs a driver (vendor library or Python package) that is not here."""


@dataclass(frozen=True, slots=True)
class RigWrench:
    """One F/T reading, sensor frame (z up, as the base frame), read-only arrays.

    Attributes:
        time_s: when it was taken, on the rig's clock (simulated or monotonic), s.
        force_n: (Fx, Fy, Fz) the arm applies to the sensor, shape (3,), N.
        torque_nm: (Tx, Ty, Tz), shape (3,), N·m.
    """

    time_s: float
    force_n: FloatArray
    torque_nm: FloatArray

    def planar_force_n(self) -> tuple[float, float]:
        """(Fx, Fy), N."""
        return (float(self.force_n[0]), float(self.force_n[1]))


class LinearActuator(abc.ABC):
    """The ball-screw carriage that imposes the endpoint position along the test axis."""

    @abc.abstractmethod
    def move_to(self, position_m: float) -> None:
        """Start moving the carriage to ``position_m`` (m from the screw's zero); returns at once.

        Raises:
            ValueError: ``position_m`` is not finite or outside the travel.
            ActuatorFaultError: the actuator refused the move.
        """

    @abc.abstractmethod
    def set_speed(self, speed_m_per_s: float) -> None:
        """Carriage speed of the following moves, m/s (> 0).

        Raises:
            ValueError: not a positive finite speed.
        """

    @property
    @abc.abstractmethod
    def position_m(self) -> float:
        """Where the carriage is, m (commanded steps on an open-loop stepper)."""

    @property
    @abc.abstractmethod
    def moving(self) -> bool:
        """Whether a move is still under way."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Halt the carriage where it is (decelerating). Never raises for a halted carriage."""

    @abc.abstractmethod
    def zero_here(self) -> None:
        """Declare the carriage's current position the zero of the screw (at the reference pose)."""

    def close(self) -> None:  # noqa: B027  # optional hook, most instruments need nothing
        """Release the connection (does not move the carriage)."""


class ForceTorqueSensor(abc.ABC):
    """A six-axis force/torque sensor."""

    @abc.abstractmethod
    def read(self) -> RigWrench:
        """One reading (sensor frame, the force the arm applies to the sensor)."""

    @property
    @abc.abstractmethod
    def mount_yaw_rad(self) -> float:
        """Rotation of the sensor's x axis from the base frame's X about z, rad."""

    def planar_force_on_sensor_base_n(self) -> tuple[float, float]:
        """The planar force the arm applies to the sensor, rotated into the base frame, N."""
        w = self.read()
        c, s = math.cos(self.mount_yaw_rad), math.sin(self.mount_yaw_rad)
        fx, fy = float(w.force_n[0]), float(w.force_n[1])
        return (c * fx - s * fy, s * fx + c * fy)

    def close(self) -> None:  # noqa: B027  # optional hook
        """Release the connection."""
