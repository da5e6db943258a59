"""The running service's context and its start-up / shut-down (layer: backend app).

:func:`lifespan_context` builds, in order: the secret key, the database (migrated), the first
admin, the control process (the robot), the session manager (lease heartbeats, recordings), the
live hub (WebSocket fan-out) and the 3D view (when given); it stops them in reverse order.
Everything is passed down from the settings read once at start-up.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import os
import secrets
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from sqlalchemy import func, select

from backend.app.db import Database
from backend.app.db.models import Role, SessionState, TherapySession, User
from backend.app.robot import RobotPort, make_robot
from backend.app.security import LoginThrottle, Passwords
from backend.app.settings import RobotMode, Settings
from backend.app.validation_runs import ValidationRuns

if TYPE_CHECKING:
    from backend.app.live import LiveHub
    from backend.app.principals import PrincipalCache
    from backend.app.sessions import SessionManager
    from backend.gate.process import Gate

__all__ = ["AppContext", "Viewer", "lifespan_context"]

_log = logging.getLogger(__name__)


class Viewer(Protocol):
    """What the lifespan needs of the 3D view (:class:`backend.app.viewer.ServiceViewer`).

    A protocol, not the class: the view calls the services, which import this module; the
    context names no module above it, not even for its types."""

    def start(self, ctx: AppContext) -> None: ...

    async def stop(self) -> None: ...


@dataclass
class AppContext:
    """Everything a request may need, built once by the lifespan."""

    settings: Settings
    secret_key: str
    db: Database
    passwords: Passwords
    limiter: LoginThrottle
    robot: RobotPort
    sessions: SessionManager
    live: LiveHub
    validation: ValidationRuns
    viewer: Viewer | None = None
    gate: Gate | None = None
    """The e-stop gate's process (None: disabled, or no control process)."""
    principals: PrincipalCache = field(default_factory=lambda: _principal_cache())
    live_connections: dict[uuid.UUID, int] = field(default_factory=dict)
    """Open live-stream WebSockets per user (backend.app.access.open_live)."""


def _principal_cache() -> PrincipalCache:
    from backend.app.principals import PrincipalCache

    return PrincipalCache()


def _start_gate(settings: Settings, secret: str, robot: RobotPort) -> Gate | None:
    """Start the e-stop gate beside the control process (None: disabled or no robot).

    Raises:
        GateError: it could not listen (the service does not start; the message says why).
    """
    from backend.control.estop_flag import Stopper
    from backend.gate import gate_key
    from backend.gate.app import GateConfig
    from backend.gate.process import Gate

    flag = robot.estop_flag()
    if not settings.gate_enabled or flag is None:
        return None
    gate = Gate(
        GateConfig(
            host=settings.host,
            port=settings.resolved_gate_port(),
            key=gate_key(secret),
            allowed_origins=settings.own_origins(),
            prefix="/gate",
            nice=settings.gate_nice,
        ),
        flag.writer(Stopper.GATE),
    )
    try:
        gate.start()
    except BaseException:
        robot.stop()
        raise
    return gate


def _secret_key(settings: Settings) -> str:
    if settings.secret_key is not None:
        return settings.secret_key.get_secret_value()
    if settings.robot is not RobotMode.SIM:  # the settings refuse this
        raise RuntimeError("a real robot needs REHAB_SECRET_KEY")
    _log.warning(
        "no REHAB_SECRET_KEY: simulator mode uses an ephemeral random key; "
        "log-ins and cookies do not survive a restart (API tokens do)"
    )
    return secrets.token_urlsafe(48)


def protect_sqlite_files(settings: Settings) -> None:
    """SQLite (password hashes, patient notes): the database, its WAL and shared-memory files
    0600, and ``data_dir`` 0700 when the database lives there (a database given by URL
    elsewhere keeps its folder's mode: it may be shared). The database file is made 0600
    before SQLite first opens it: SQLite gives the WAL and -shm files its mode."""
    from sqlalchemy.engine import make_url

    url = make_url(settings.resolved_database_url())
    if not url.drivername.startswith("sqlite") or not url.database or url.database == ":memory:":
        return
    db_file = Path(url.database)
    if settings.database_url is None:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        settings.data_dir.chmod(0o700)
    db_file.parent.mkdir(parents=True, exist_ok=True)
    os.close(os.open(db_file, os.O_CREAT | os.O_WRONLY, 0o600))
    for f in (db_file, Path(f"{db_file}-wal"), Path(f"{db_file}-shm")):
        with contextlib.suppress(FileNotFoundError):
            f.chmod(0o600)


def ensure_first_admin(db: Database, passwords: Passwords, settings: Settings) -> None:
    """Create the first admin when there is no user: from REHAB_ADMIN_PASSWORD, or a random
    password printed once."""
    with db.writer() as s:
        if s.scalar(select(func.count()).select_from(User)):
            return
        given = settings.admin_password
        password = given.get_secret_value() if given is not None else secrets.token_urlsafe(12)
        s.add(
            User(
                username=settings.admin_username,
                password_hash=passwords.hash(password),
                role=Role.ADMIN,
                # A printed password has been on a console: its owner must replace it.
                password_change_required=given is None,
            )
        )
    if given is None:
        # Printed once, on the console only (not the log file): it is not stored anywhere.
        print(
            "\n*** first start: created the admin account "
            f"'{settings.admin_username}' with password  {password}  "
            "(shown once; you will be asked to change it at the first log-in) ***\n",
            flush=True,
        )
    else:
        _log.info(
            "first start: created admin '%s' from REHAB_ADMIN_PASSWORD", settings.admin_username
        )


def _last_sample_at(s: Any, row: TherapySession) -> dt.datetime | None:
    """The wall-clock time of a session's last recorded sample: its last chunk's last
    monotonic stamp, placed on the wall clock by the latest event that carries both clocks."""
    from backend.app.db.models import RecordingChunk, SessionEvent
    from backend.app.recording import decode_chunk

    chunk = s.scalars(
        select(RecordingChunk)
        .where(RecordingChunk.session_id == row.id)
        .order_by(RecordingChunk.seq.desc())
        .limit(1)
    ).first()
    anchor = s.scalars(
        select(SessionEvent)
        .where(SessionEvent.session_id == row.id, SessionEvent.t_monotonic_s.is_not(None))
        .order_by(SessionEvent.id.desc())
        .limit(1)
    ).first()
    if chunk is None or anchor is None or anchor.t_monotonic_s is None:
        return None
    rows = decode_chunk(chunk.data, chunk.n_samples, chunk.codec)
    t_last_s = float(rows["t_monotonic_s"][-1])
    at: dt.datetime = anchor.at
    if at.tzinfo is None:
        at = at.replace(tzinfo=dt.UTC)
    return at + dt.timedelta(seconds=t_last_s - anchor.t_monotonic_s)


def mark_interrupted(db: Database) -> int:
    """Sessions left active by a previous run (a crash): mark them aborted and interrupted;
    ``ended_at`` is the session's last recorded sample (the restart time without one)."""
    from backend.app.db.models import SessionEvent, utcnow

    active = (
        SessionState.CALIBRATED,
        SessionState.ARMED,
        SessionState.RUNNING,
        SessionState.PAUSED,
        SessionState.STOPPED,
    )
    with db.writer() as s:
        rows = s.scalars(select(TherapySession).where(TherapySession.state.in_(active))).all()
        for r in rows:
            s.add(
                SessionEvent(
                    session_id=r.id,
                    source="service",
                    kind="interrupted",
                    message=f"the service stopped while the session was {r.state}; marked "
                    "interrupted at restart",
                )
            )
            r.state = SessionState.ABORTED
            r.interrupted = True
            r.abort_reason = "interrupted: the service stopped during the session"
            r.ended_at = _last_sample_at(s, r) or utcnow()
        n = len(rows)
    if n:
        _log.warning("marked %d session(s) interrupted (the service stopped during them)", n)
    return n


@contextlib.asynccontextmanager
async def lifespan_context(
    settings: Settings, *, viewer: Viewer | None = None
) -> AsyncIterator[AppContext]:
    """Start everything, yield the context, stop everything in reverse order.

    ``viewer`` (built and mounted by the app factory) is started last and stopped first.
    """
    import anyio.to_thread

    from backend.app.live import LiveHub
    from backend.app.sessions import SessionManager

    # The event loop's thread pool (the blocking routes run there): sized by the settings.
    anyio.to_thread.current_default_thread_limiter().total_tokens = settings.worker_threads
    secret = _secret_key(settings)
    protect_sqlite_files(settings)
    db = Database(settings.resolved_database_url())
    db.migrate()
    passwords = Passwords(
        time_cost=settings.argon2_time_cost,
        memory_kib=settings.argon2_memory_kib,
        max_concurrent=settings.max_concurrent_verifies,
    )
    ensure_first_admin(db, passwords, settings)
    mark_interrupted(db)
    robot = make_robot(settings)
    robot.start()
    gate = _start_gate(settings, secret, robot)
    try:
        manager = SessionManager(settings, db, robot)
        manager.start()
        try:
            hub = LiveHub(settings, robot, manager)
            await hub.start()
            validation = ValidationRuns(settings.data_dir / "validation")
            try:
                ctx = AppContext(
                    settings=settings,
                    secret_key=secret,
                    db=db,
                    passwords=passwords,
                    limiter=LoginThrottle(
                        free_failures=settings.login_attempts_per_minute,
                        global_failures_per_minute=settings.login_global_failures_per_minute,
                    ),
                    robot=robot,
                    sessions=manager,
                    live=hub,
                    validation=validation,
                    viewer=viewer,
                    gate=gate,
                )
                if viewer is not None:
                    viewer.start(ctx)
                try:
                    yield ctx
                finally:
                    if viewer is not None:
                        await viewer.stop()
            finally:
                validation.stop()
                await hub.stop()
        finally:
            manager.stop()
    finally:
        if gate is not None:
            gate.stop()
        robot.stop()
        db.dispose()
