"""The rig the validation runner drives: arm + linear actuator + F/T sensor + clock
(layer: backend validation, on the control process's arm interface).

:class:`Rig` is what :func:`backend.validation.runner.run_protocol` needs. Two
implementations, the same code path above them:

- :class:`SimRig` — :class:`hardware.rig.sim.SimulatedRig` (plant pinned to a simulated
  carriage, firmware twins, the real driver) behind :class:`backend.control.arm.CanArm`;
  :meth:`~SimRig.wait_next_cycle` advances *simulated* time by one control period, so a run is
  deterministic and faster than real time.
- :class:`HardwareRig` — any :class:`backend.control.arm.Arm` (the CAN arm) with a real
  :class:`~hardware.rig.interfaces.LinearActuator` and
  :class:`~hardware.rig.interfaces.ForceTorqueSensor`; :meth:`~HardwareRig.wait_next_cycle`
  sleeps to the next deadline of a monotonic clock (``next_due += period``).

The runner runs the control loop itself (it is the only client of the arm during a test); it
does not need the web service or the control process.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

from backend.control.arm import Arm, CanArm, JointCommand
from backend.control.config import ArmCalibration, JointCalibration
from hardware.arm import ArmGeometry
from hardware.rig.interfaces import ForceTorqueSensor, LinearActuator, RigError
from hardware.rig.sim import SimRigConfig, SimulatedRig

__all__ = ["HardwareRig", "Rig", "RigSetupError", "SimRig"]

Pair = tuple[float, float]


class RigSetupError(RigError):
    """The rig is not set up for the test (arm not at the reference pose, ...)."""


class Rig(Protocol):
    """What the validation runner drives."""

    geometry: ArmGeometry
    arm: Arm
    actuator: LinearActuator
    sensor: ForceTorqueSensor

    def now_s(self) -> float:
        """The rig's clock (simulated or monotonic), s."""
        ...

    def prepare(self, q0_rad: Pair, direction: Pair) -> None:
        """Get ready for a test at pose ``q0_rad`` with the screw along ``direction``
        (base frame, unit): the endpoint pinned to the carriage, the carriage at its zero."""
        ...

    def wait_next_cycle(self, period_s: float) -> None:
        """Return at the start of the next control period."""
        ...

    def metadata(self) -> dict[str, object]:
        """The rig's description for the run's metadata."""
        ...

    def close(self) -> None:
        """Release everything (after the safe state)."""
        ...


class SimRig:
    """The simulated rig in simulated time (see the module docstring).

    Args:
        config: the simulated rig (see :mod:`backend.validation.presets`).
        description: a label for the metadata (e.g. the preset's name).
    """

    def __init__(self, config: SimRigConfig, *, description: str = "simulated") -> None:
        self.hw = SimulatedRig(config)
        self.geometry = config.plant.geometry
        ids = config.motor_ids
        calibration = ArmCalibration(
            joints=(
                JointCalibration(motor_id=ids[0], name="shoulder"),
                JointCalibration(motor_id=ids[1], name="elbow"),
            )
        )
        self.arm: Arm = CanArm(self.hw.driver, calibration)
        self.actuator: LinearActuator = self.hw.actuator
        self.sensor: ForceTorqueSensor = self.hw.sensor
        self._description = description

    def now_s(self) -> float:
        """Simulated time, s."""
        return self.hw.time_s

    def prepare(self, q0_rad: Pair, direction: Pair) -> None:
        """Mount the arm at rest at ``q0_rad``, pinned to the carriage at zero."""
        self.hw.mount(q0_rad, direction)
        self.actuator.zero_here()

    def wait_next_cycle(self, period_s: float) -> None:
        """Advance the physics by one control period (simulated time)."""
        self.hw.advance(period_s)

    def metadata(self) -> dict[str, object]:
        """The simulated rig's parameters."""
        return {"description": self._description, **self.hw.metadata()}

    def close(self) -> None:
        """Close the simulated buses."""
        self.hw.close()


class HardwareRig:
    """The real rig: an arm, the ball screw and the F/T sensor, in real time.

    The operator mounts the arm at the test's reference pose, pins the endpoint to the sensor
    and zeroes the carriage there; :meth:`prepare` checks the pose with one zero-gain exchange.

    Args:
        arm: the CAN arm (``backend.control.arm.make_arm``).
        actuator: e.g. ``hardware.rig.open_serial_actuator("/dev/ttyACM0")``.
        sensor: the F/T sensor.
        geometry: the arm's geometry.
        pose_tolerance_rad: how far the measured pose may be from the test's, rad.
        clock / sleep: monotonic clock and sleep (injectable), s.
    """

    def __init__(
        self,
        arm: Arm,
        actuator: LinearActuator,
        sensor: ForceTorqueSensor,
        geometry: ArmGeometry,
        *,
        pose_tolerance_rad: float = math.radians(2.0),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.arm = arm
        self.actuator = actuator
        self.sensor = sensor
        self.geometry = geometry
        self._tol = pose_tolerance_rad
        self._clock = clock
        self._sleep = sleep
        self._next_due: float | None = None

    def now_s(self) -> float:
        """Monotonic time, s."""
        return self._clock()

    def prepare(self, q0_rad: Pair, direction: Pair) -> None:
        """Check the arm is at ``q0_rad`` (zero gains) and zero the carriage here.

        Raises:
            RigSetupError: the measured pose is off by more than the tolerance, or no reply.
        """
        reading = self.arm.cycle(JointCommand.zero())
        if not all(reading.valid):
            raise RigSetupError("the motors did not answer: is the arm powered and enabled?")
        err = max(abs(reading.q_rad[i] - q0_rad[i]) for i in (0, 1))
        if err > self._tol:
            raise RigSetupError(
                f"the arm is at ({math.degrees(reading.q_rad[0]):.1f}°, "
                f"{math.degrees(reading.q_rad[1]):.1f}°), not at the test's pose "
                f"({math.degrees(q0_rad[0]):.1f}°, {math.degrees(q0_rad[1]):.1f}°): "
                "mount the rig at the reference pose"
            )
        self.actuator.zero_here()
        self._next_due = None

    def wait_next_cycle(self, period_s: float) -> None:
        """Sleep to the next deadline (``next_due += period``; re-anchored when late)."""
        now = self._clock()
        if self._next_due is None or now - self._next_due > period_s:
            self._next_due = now
        self._next_due += period_s
        delay = self._next_due - self._clock()
        if delay > 0:
            self._sleep(delay)

    def metadata(self) -> dict[str, object]:
        """What the rig is."""
        return {
            "kind": "hardware",
            "arm": type(self.arm).__name__,
            "actuator": type(self.actuator).__name__,
            "sensor": type(self.sensor).__name__,
        }

    def close(self) -> None:
        """Close the actuator and the sensor (the arm belongs to the caller)."""
        self.actuator.close()
        self.sensor.close()
