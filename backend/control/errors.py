"""Exceptions of the control process (layer: backend control process).

Run-time trouble inside the loop (faults, rejected commands) is reported as *values* (events,
latched faults); these exceptions are for callers that misuse the API or a process that cannot
start.
"""

from __future__ import annotations

__all__ = ["ControlError", "ControlProcessError", "LimitsError"]


class ControlError(Exception):
    """Base class of every exception the control package raises."""


class LimitsError(ControlError, ValueError):
    """Limits that are inconsistent, or patient limits that would loosen the clinic's."""


class ControlProcessError(ControlError):
    """The control process could not start, died, or did not answer in time."""
