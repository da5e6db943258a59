"""The FastAPI application factory (layer: backend app).

Nothing is built at import time: :func:`create_app` takes typed settings; the lifespan
(:func:`backend.app.context.lifespan_context`) builds the database, the control process and
the rest when the server starts, and stops them in reverse order.
"""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from backend.app.api.errors import install_domain_error_handlers
from backend.app.api.routes import (
    audit,
    auth,
    doses,
    exercises,
    health,
    live,
    notes,
    outcomes,
    patients,
    plans,
    prescriptions,
    reports,
    robot,
    sessions,
    stiffness,
    users,
    validation,
    workspace,
)
from backend.app.context import lifespan_context
from backend.app.errors import install_error_handlers
from backend.app.middleware import install_middleware
from backend.app.settings import RobotMode, Settings

DESCRIPTION = """
REST API of the rehabilitation robot's therapist service.

**Research use only — not a medical device.** The hardware e-stop (a power cut) is independent
of all software.

Units: SI and radians everywhere (N/m, N m/rad, metres, radians); degrees appear only in the
dashboard. The stiffness routes are pure computation on no patient data and need no log-in;
every other route except `/api/health` and `/api/auth/token` needs a log-in
(`Authorization: Bearer <token>` or the `rehab_session` cookie).

Roles: **admin** (users, audit log), **therapist** (own patients, prescriptions, sessions,
control), **researcher** (read-only, pseudonymised: no notes; never controls the robot).
"""

TAGS = [
    {"name": "health", "description": "Liveness for the deployment."},
    {"name": "auth", "description": "Log-in (OAuth2 password flow), cookie, API tokens."},
    {"name": "users", "description": "Accounts (admins)."},
    {"name": "patients", "description": "Pseudonymised patients, caps, export, erasure."},
    {"name": "prescriptions", "description": "Versioned stiffness prescriptions."},
    {"name": "sessions", "description": "Therapy sessions: state machine, lease, recording."},
    {"name": "exercises", "description": "Exercises of a running session: start, stop, list."},
    {"name": "outcomes", "description": "Outcome measures, progress, CSV and FHIR export."},
    {"name": "notes", "description": "Therapists' notes on sessions (audited)."},
    {"name": "plans", "description": "Therapy plans and the next block of a plan in a session."},
    {"name": "workspace", "description": "The patient's workspace, recorded by hand."},
    {"name": "dose", "description": "Repetitions, moving and assisted time per session and week."},
    {"name": "reports", "description": "The printable progress report (PDF)."},
    {"name": "robot", "description": "Robot status and the software e-stop."},
    {"name": "audit", "description": "Append-only audit log (admins)."},
    {"name": "stiffness", "description": "The stiffness mapper: pure computation."},
    {"name": "validation", "description": "The stiffness validation experiment (simulated rig)."},
]


def create_app(settings: Settings, *, freeze_heap: bool = False) -> FastAPI:
    """Build the application from ``settings`` (documentation served offline at /docs).

    ``freeze_heap`` (the service's own process, ``python -m backend``): once started, move
    every object alive into the garbage collector's permanent generation (``gc.freeze``). A
    full collection then scans only what the service made since start-up. Measured on the
    2-vCPU target under the REST + live-stream load of ``benchmarks/service.py``: a full
    collection every ~2 s, each a pause of every request, live stream and heartbeat of
    83-120 ms unfrozen, 5-17 ms frozen. Tests leave it off (one process, many apps).
    """

    viewer = None
    if settings.viewer and settings.robot is not RobotMode.DISABLED:
        from backend.app.viewer import ServiceViewer

        viewer = ServiceViewer(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with lifespan_context(settings, viewer=viewer) as ctx:
            app.state.ctx = ctx
            if freeze_heap:
                gc.collect()
                gc.freeze()
            yield

    app = FastAPIOffline(
        title="Rehab stiffness service",
        version="0.1.0",
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
    )
    app.state.settings = settings
    install_domain_error_handlers(app)
    install_error_handlers(app)
    install_middleware(app, settings)
    for r in (
        health,
        auth,
        users,
        patients,
        prescriptions,
        sessions,
        exercises,
        outcomes,
        notes,
        plans,
        workspace,
        doses,
        reports,
        robot,
        audit,
        stiffness,
        validation,
    ):
        app.include_router(r.router, prefix="/api")
    app.include_router(live.router, prefix="/api")
    if viewer is not None:
        # The live 3D view behind the dashboard's log-in (the session page embeds /viewer/).
        app.mount("/viewer", viewer.proxy, name="viewer")
    mount_dashboard(app, settings.frontend_dir)
    return app


def mount_dashboard(app: FastAPI, frontend_dir: Path) -> None:
    """The therapist dashboard: ``/`` is its page, ``/app/...`` its files (no build step)."""
    index = frontend_dir / "index.html"
    if not index.is_file():
        raise RuntimeError(f"the dashboard is missing: {index} (REHAB_FRONTEND_DIR)")

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(index, headers={"Cache-Control": "no-cache"})

    app.mount("/app", StaticFiles(directory=frontend_dir), name="dashboard")
