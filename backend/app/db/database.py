"""The database: engine, pragmas, migrations at start-up, and the single writer (layer: backend
app persistence).

SQLite (the embedded default) runs in WAL mode with ``synchronous=FULL`` (an acknowledged commit
survives a kill -9 or power cut) and a foreign-key check; every write transaction of the process
is serialised by one lock (SQLite 3.7.0-3.51.2 can corrupt a WAL database with concurrent
writers). PostgreSQL is used by URL with ``synchronous_commit=on``; the same lock keeps the
single-writer discipline (writes are short, so it costs little).

``credentials_version`` counts the changes of users, auth sessions and API tokens made through
this database: the service caches validated credentials for a moment and a change makes every
cached one stale at once (a revoked token or a deactivated account is refused at its next
request).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from backend.app.db.models import ApiToken, AuthSession, User

__all__ = ["Database"]

_log = logging.getLogger(__name__)
_HERE = Path(__file__).resolve().parent


class Database:
    """One engine, a session factory and the write lock. Built by the app's lifespan.

    Args:
        url: SQLAlchemy URL (``sqlite:///path`` or ``postgresql+psycopg://...``).
    """

    def __init__(self, url: str) -> None:
        u = make_url(url)
        self.url = u
        self.is_sqlite = u.get_backend_name() == "sqlite"
        kwargs: dict[str, Any] = {}
        if self.is_sqlite:
            if u.database and u.database != ":memory:":
                Path(u.database).parent.mkdir(parents=True, exist_ok=True)
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
            # More pooled connections than the thread pool has threads (REHAB_WORKER_THREADS,
            # at most 40) plus the service's own: a request holds one from its first query to
            # its end, and the default 5 (+10 overflow, closed on return) opened and closed a
            # connection, pragmas included, per request under load.
            kwargs["pool_size"] = 40
            kwargs["max_overflow"] = 10
        else:
            kwargs["pool_pre_ping"] = True
            kwargs["pool_size"] = 10
            kwargs["connect_args"] = {"options": "-c synchronous_commit=on"}
        self.engine: Engine = create_engine(u, **kwargs)
        if self.is_sqlite:
            event.listen(self.engine, "connect", _sqlite_pragmas)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self.write_lock = threading.RLock()
        self._version_lock = threading.Lock()
        self.credentials_version = 0
        """Bumped by every flush, commit and rollback that touches users, auth sessions or API
        tokens (a read that began before a bump is never cached as current)."""
        event.listen(self._sessions, "after_flush", self._after_flush)
        event.listen(self._sessions, "after_commit", self._after_end)
        event.listen(self._sessions, "after_soft_rollback", self._after_soft_rollback)

    def _after_flush(self, session: Session, _context: Any) -> None:
        kinds = (User, AuthSession, ApiToken)
        if any(isinstance(o, kinds) for o in (*session.new, *session.dirty, *session.deleted)):
            session.info["credentials_touched"] = True
            self._bump_credentials()

    def _after_end(self, session: Session) -> None:
        if session.info.pop("credentials_touched", False):
            self._bump_credentials()

    def _bump_credentials(self) -> None:
        with self._version_lock:
            self.credentials_version += 1

    def _after_soft_rollback(self, session: Session, _previous: Any) -> None:
        self._after_end(session)

    def migrate(self) -> None:
        """Apply every Alembic migration (idempotent)."""
        cfg = alembic_config()
        with self.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")
        _log.info("database %s at the latest migration", self.url.render_as_string())

    def dispose(self) -> None:
        """Close every pooled connection."""
        self.engine.dispose()

    def session(self) -> Session:
        """A new session (the caller closes it)."""
        return self._sessions()

    @contextmanager
    def writer(self) -> Iterator[Session]:
        """A write transaction under the process-wide write lock: commit or roll back."""
        with self.write_lock, self._sessions() as s, s.begin():
            yield s

    @contextmanager
    def reader(self) -> Iterator[Session]:
        """A read-only session."""
        with self._sessions() as s:
            yield s


def alembic_config() -> Config:
    """The Alembic configuration shipped in the package (works from any working directory)."""
    cfg = Config(str(_HERE / "alembic.ini"))
    cfg.set_main_option("script_location", str(_HERE / "migrations"))
    return cfg


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=FULL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()
