"""The FastAPI application factory (layer: backend app).

Nothing is built at import time: :func:`create_app` takes typed settings.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from backend.app.api.routes import health, stiffness
from backend.app.errors import install_error_handlers
from backend.app.settings import Settings

DESCRIPTION = """
REST API of the rehabilitation robot's therapist service.

**Research use only — not a medical device.**

Units: SI and radians everywhere (N/m, N m/rad, metres, radians); degrees appear only in the
dashboard. The stiffness routes are pure computation on no patient data.
"""


def create_app(settings: Settings) -> FastAPI:
    """Build the application from ``settings`` (documentation served offline at /docs)."""
    app = FastAPIOffline(
        title="Rehab stiffness service",
        version="0.1.0",
        description=DESCRIPTION,
        openapi_tags=[
            {"name": "health", "description": "Liveness for the deployment."},
            {"name": "stiffness", "description": "The stiffness mapper: pure computation."},
        ],
    )
    app.state.settings = settings
    install_error_handlers(app)
    app.include_router(health.router, prefix="/api")
    app.include_router(stiffness.router, prefix="/api")
    return app
