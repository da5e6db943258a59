"""The stiffness-validation rig: linear actuator and force/torque sensor (layer: hardware, rig).

Public surface::

    from hardware.rig import LinearActuator, ForceTorqueSensor, RigWrench
    from hardware.rig import SerialLinearActuator, open_serial_actuator   # TB6600 + Arduino
    from hardware.rig import SimulatedRig, SimRigConfig                   # the simulated rig
    from hardware.rig.ati_netft import NetFtSensor, read_netft_scaling    # ATI Net F/T (RDT)
    from hardware.rig.ati_daq import AtiDaqSensor                         # ATI F/T on an NI DAQ
    from hardware.rig.ati_calibration import load_ati_calibration        # its .cal file

The serial protocol is in ``SERIAL_PROTOCOL.md``; the Arduino sketch in
``arduino/linear_actuator/``. The F/T sensor paths: ATI's Net F/T box over RDT/UDP
(:mod:`hardware.rig.ati_netft`, bytes in :mod:`hardware.rig.netft_rdt`, an emulated box in
:mod:`hardware.rig.netft_emulator`), or the transducer's gauges on an NI DAQ card through
``nidaqmx`` (:mod:`hardware.rig.ati_daq`) with its calibration file
(:mod:`hardware.rig.ati_calibration`); the paper's Gamma is :mod:`hardware.rig.ati_gamma`.
``pyserial`` and ``nidaqmx`` are the optional ``rig`` extra (README.md here).
:mod:`hardware.rig.sim` imports the simulator (not needed on the robot): it is loaded lazily.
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
