"""The live 3D view of the arm (layer: backend viewer; viser behind the service's login).

Public surface::

    from backend.viewer import ViewerService, ViewerProxy, ViewerState, ConnectionRegistry

See :mod:`backend.viewer.server` (the loopback viser server, render thread, controls),
:mod:`backend.viewer.proxy` (the authenticated reverse proxy the service mounts) and
:mod:`backend.viewer.scene` (the pure scene model and its drawing conventions).
"""

from backend.viewer.controls import ControlLimits
from backend.viewer.proxy import ViewerProxy
from backend.viewer.registry import ConnectionRegistry
from backend.viewer.server import ViewerService
from backend.viewer.state import (
    ApplyResult,
    ExerciseView,
    ForceSource,
    PrescriptionRequest,
    SessionState,
    ViewerState,
)

__all__ = [
    "ApplyResult",
    "ConnectionRegistry",
    "ControlLimits",
    "ExerciseView",
    "ForceSource",
    "PrescriptionRequest",
    "SessionState",
    "ViewerProxy",
    "ViewerService",
    "ViewerState",
]
