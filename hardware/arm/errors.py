"""Arm-model errors (layer: hardware, pure math). All are ``ValueError`` subclasses."""

from __future__ import annotations


class ArmModelError(ValueError):
    """Base class of every error the arm model raises."""


class OutsideWorkspaceError(ArmModelError):
    """An endpoint position lies outside the reachable annulus |l1 - l2| <= r <= l1 + l2."""


class SingularPoseError(ArmModelError):
    """A pose is at (or too near) the singularity cos(theta1 - theta2) = 0."""


class JointLimitError(ArmModelError):
    """A joint angle lies outside the configured joint limits."""
