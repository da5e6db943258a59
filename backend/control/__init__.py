"""The control process: the fixed-rate loop that owns the CAN bus, its safety supervisor, the
controllers, and the client the service uses (layer: backend control process).

Public surface::

    from backend.control import ControlClient, ControlConfig, SimArmConfig, CanArmConfig
    from backend.control import messages  # Arm, EStop, Heartbeat, SetPrescription, ...

Start-up chooses the arm (:class:`SimArmConfig` → the simulated arm on the virtual bus, the
default; :class:`CanArmConfig` → the real arm); nothing else in the process knows which.
"""

from backend.control import messages
from backend.control.arm import (
    Arm,
    ArmFault,
    ArmFaultKind,
    ArmReading,
    CanArm,
    JointCommand,
    Simulation,
    make_arm,
)
from backend.control.blackbox import BLACKBOX_DTYPE
from backend.control.config import (
    ArmCalibration,
    ArmConfig,
    CanArmConfig,
    ControlConfig,
    ControllerConfig,
    JointCalibration,
    LoopConfig,
    PatientLimits,
    SafeStateKind,
    SafetyLimits,
    SimArmConfig,
    SupervisorConfig,
)
from backend.control.controllers import ControlMode, ModeManager, Prescription
from backend.control.errors import ControlError, ControlProcessError, LimitsError
from backend.control.estimator import ArmState, ForceSource, estimate_state
from backend.control.ipc import ControlClient
from backend.control.messages import (
    Command,
    Event,
    EventKind,
    FaultCode,
    LatchedFault,
    LoopStats,
    StateSnapshot,
)
from backend.control.sim_arm import SimulatedArm
from backend.control.supervisor import Action, Supervisor

__all__ = [
    "BLACKBOX_DTYPE",
    "Action",
    "Arm",
    "ArmCalibration",
    "ArmConfig",
    "ArmFault",
    "ArmFaultKind",
    "ArmReading",
    "ArmState",
    "CanArm",
    "CanArmConfig",
    "Command",
    "ControlClient",
    "ControlConfig",
    "ControlError",
    "ControlMode",
    "ControlProcessError",
    "ControllerConfig",
    "Event",
    "EventKind",
    "FaultCode",
    "ForceSource",
    "JointCalibration",
    "JointCommand",
    "LatchedFault",
    "LimitsError",
    "LoopConfig",
    "LoopStats",
    "ModeManager",
    "PatientLimits",
    "Prescription",
    "SafeStateKind",
    "SafetyLimits",
    "SimArmConfig",
    "SimulatedArm",
    "Simulation",
    "StateSnapshot",
    "Supervisor",
    "SupervisorConfig",
    "estimate_state",
    "make_arm",
    "messages",
]
