"""The arm model: geometry and kinematics of the 2-DOF planar arm (layer: hardware, pure numpy)."""

from hardware.arm.errors import (
    ArmModelError,
    JointLimitError,
    OutsideWorkspaceError,
    SingularPoseError,
)
from hardware.arm.geometry import DEFAULT_GEOMETRY, ArmGeometry
from hardware.arm.kinematics import (
    check_joint_limits,
    check_not_singular,
    elbow_branch,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_masked,
    jacobian,
    jacobian_determinant,
    second_derivatives,
    singularity_margin_rad,
    within_joint_limits,
)

__all__ = [
    "DEFAULT_GEOMETRY",
    "ArmGeometry",
    "ArmModelError",
    "JointLimitError",
    "OutsideWorkspaceError",
    "SingularPoseError",
    "check_joint_limits",
    "check_not_singular",
    "elbow_branch",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_masked",
    "jacobian",
    "jacobian_determinant",
    "second_derivatives",
    "singularity_margin_rad",
    "within_joint_limits",
]
