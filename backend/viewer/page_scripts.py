"""The service's additions to viser's page (layer: backend viewer; served by the proxy).

viser's client is one prebuilt HTML file; what the view needs beyond it is a script the proxy
adds to that page (:class:`~backend.viewer.proxy.PageScript`). Each script's source sits beside
this module as a ``.js`` file (package data).
"""

from __future__ import annotations

from importlib.resources import files

from backend.viewer.proxy import PageScript

__all__ = ["ESC_ESTOP_SCRIPT_NAME", "esc_estop_script"]

ESC_ESTOP_SCRIPT_NAME = "esc-estop.js"
"""The Esc key's e-stop script, as served by the proxy (``/viewer/esc-estop.js``)."""


def esc_estop_script(estop_url: str) -> PageScript:
    """Esc sends the software e-stop from any focus inside the view (``esc_estop.js``): a POST
    to ``estop_url`` (same origin, the log-in cookie), the same e-stop as the view's E-STOP
    button (the robot-wide one)."""
    if not estop_url.startswith("/"):
        raise ValueError(f"estop_url must be a path on the service's origin, not {estop_url!r}")
    source = files("backend.viewer").joinpath("esc_estop.js").read_bytes()
    return PageScript(source=source, data={"estop-url": estop_url})
