"""The stiffness mapper (layer: backend, pure numpy on hardware's arm model).

Public surface::

    from backend.stiffness import Method, map_stiffness, stiffness_matrix, workspace_map
"""

from backend.stiffness.analysis import (
    ForceProfile,
    achieved_stiffness,
    default_path_m,
    force_profile,
    reachability_residual,
)
from backend.stiffness.command_path import (
    AmplitudeAccuracy,
    CommandPathAccuracy,
    HybridLaw,
    command_path_accuracy,
)
from backend.stiffness.envelope import EnvelopeCheck, EnvelopeShape, check_envelope
from backend.stiffness.hybrid import (
    damping_from_stiffness,
    hybrid_command,
    hybrid_feedforward_nm,
    target_torque_nm,
)
from backend.stiffness.limits import AK70_10, ClinicCaps, LimitKind, MotorLimits, Violation
from backend.stiffness.mapper import MappingResult, map_stiffness, torque_law
from backend.stiffness.maps import Axis, WorkspaceMap, grid_over_limits, workspace_map
from backend.stiffness.methods import JointStiffness, Method, joint_stiffness
from backend.stiffness.runtime_limits import RuntimeLimits, command_limit_checks
from backend.stiffness.target import (
    Ellipse,
    StiffnessTargetError,
    directional_stiffness,
    ellipse_of,
    stiffness_from_ellipse,
    stiffness_matrix,
    validate_stiffness,
    worst_directional_error,
)
from backend.stiffness.wire import DEFAULT_GRID, CommandGrid

__all__ = [
    "AK70_10",
    "DEFAULT_GRID",
    "AmplitudeAccuracy",
    "Axis",
    "ClinicCaps",
    "CommandGrid",
    "CommandPathAccuracy",
    "Ellipse",
    "EnvelopeCheck",
    "EnvelopeShape",
    "ForceProfile",
    "HybridLaw",
    "JointStiffness",
    "LimitKind",
    "MappingResult",
    "Method",
    "MotorLimits",
    "RuntimeLimits",
    "StiffnessTargetError",
    "Violation",
    "WorkspaceMap",
    "achieved_stiffness",
    "check_envelope",
    "command_limit_checks",
    "command_path_accuracy",
    "damping_from_stiffness",
    "default_path_m",
    "directional_stiffness",
    "ellipse_of",
    "force_profile",
    "grid_over_limits",
    "hybrid_command",
    "hybrid_feedforward_nm",
    "joint_stiffness",
    "map_stiffness",
    "reachability_residual",
    "stiffness_from_ellipse",
    "stiffness_matrix",
    "target_torque_nm",
    "torque_law",
    "validate_stiffness",
    "workspace_map",
    "worst_directional_error",
]
