"""The stiffness-validation rig: linear actuator and force/torque sensor (layer: hardware, rig).

Public surface::

    from hardware.rig import LinearActuator, ForceTorqueSensor, RigWrench
    from hardware.rig import SerialLinearActuator, open_serial_actuator   # TB6600 + Arduino
    from hardware.rig import SimulatedRig, SimRigConfig                   # the simulated rig

The serial protocol is in ``SERIAL_PROTOCOL.md``; the Arduino sketch in
``arduino/linear_actuator/``. The real F/T sensor (:mod:`hardware.rig.ati_gamma`) is a
hardware-only stub. :mod:`hardware.rig.sim` imports the simulator (not needed on the robot):
it is loaded lazily.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hardware.rig.interfaces import (
    ActuatorFaultError,
    ForceTorqueSensor,
    HardwareDriverMissingError,
    LinearActuator,
    RigError,
    RigProtocolError,
    RigWrench,
)
from hardware.rig.serial_actuator import (
    ActuatorConfig,
    ActuatorStatus,
    LineStream,
    SerialLinearActuator,
    open_serial_actuator,
)

if TYPE_CHECKING:
    from hardware.rig.sim import SimRigConfig, SimulatedRig

__all__ = [
    "ActuatorConfig",
    "ActuatorFaultError",
    "ActuatorStatus",
    "ForceTorqueSensor",
    "HardwareDriverMissingError",
    "LineStream",
    "LinearActuator",
    "RigError",
    "RigProtocolError",
    "RigWrench",
    "SerialLinearActuator",
    "SimRigConfig",
    "SimulatedRig",
    "open_serial_actuator",
]


def __getattr__(name: str) -> Any:
    if name in ("SimRigConfig", "SimulatedRig"):
        from hardware.rig import sim

        return getattr(sim, name)
    raise AttributeError(f"module 'hardware.rig' has no attribute {name!r}")
