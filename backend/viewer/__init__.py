"""The live 3D view of the arm (layer: backend viewer; viser behind the service's login).

Public surface::

    from backend.viewer import ViewerService, ViewerProxy, ViewerState, ConnectionRegistry

See :mod:`backend.viewer.server` (the loopback viser server, render thread, controls),
:mod:`backend.viewer.proxy` (the authenticated reverse proxy the service mounts, with the
page scripts of :mod:`backend.viewer.page_scripts`: Esc = e-stop inside the view) and
:mod:`backend.viewer.scene` (the pure scene model and its drawing conventions).
"""

from backend.viewer.controls import ControlLimits
from backend.viewer.page_scripts import ESC_ESTOP_SCRIPT_NAME, esc_estop_script
from backend.viewer.proxy import PageScript, ViewerProxy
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
    "ESC_ESTOP_SCRIPT_NAME",
    "ApplyResult",
    "ConnectionRegistry",
    "ControlLimits",
    "ExerciseView",
    "ForceSource",
    "PageScript",
    "PrescriptionRequest",
    "SessionState",
    "ViewerProxy",
    "ViewerService",
    "ViewerState",
    "esc_estop_script",
]
