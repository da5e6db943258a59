"""The sessions' database writer: one thread, one queue, in order (layer: backend app).

The pump and the request threads queue small jobs (a recording chunk, a batch of session
events, the close of an exercise run); the writer runs them in batches of up to
:data:`BATCH` in one transaction. :meth:`Writer.flush` returns once every job queued before
it is committed. A failed batch is retried job by job, so one bad row drops
only itself. One writer, in order: SQLite wants a single writer (SERVICE.md) and a session's
chunks must land in sequence.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

from sqlalchemy.orm import Session

from backend.app.db import Database

__all__ = ["BATCH", "Job", "Writer"]

_log = logging.getLogger(__name__)

Job = Callable[[Session], None]
"""One write, run in the writer's transaction."""
BATCH = 64
"""Jobs per transaction at most."""


class Writer:
    """The writer thread and its queue (:meth:`start`, :meth:`put`, :meth:`flush`,
    :meth:`stop`)."""

    def __init__(self, db: Database) -> None:
        self._db = db
        self._q: queue.Queue[Job | threading.Event | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self.done = 0
        """Jobs written so far."""

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="db-writer", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, then end the thread."""
        self._q.put(None)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def put(self, job: Job) -> None:
        """Queue ``job`` (never blocks)."""
        self._q.put(job)

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until every job queued before this call is written (committed: a reader
        that starts after it sees them)."""
        done = threading.Event()
        self._q.put(done)
        done.wait(timeout_s)

    def _run(self) -> None:
        while True:
            jobs, flushed, end = self._batch()
            if jobs:
                self._run_jobs(jobs)
            if flushed is not None:
                flushed.set()  # after the commit of every job queued before the flush
            if end:
                return

    def _batch(self) -> tuple[list[Job], threading.Event | None, bool]:
        """Up to :data:`BATCH` jobs (waiting for the first), the flush that ended the batch
        (or None), and whether the writer stops after it."""
        jobs: list[Job] = []
        item = self._q.get()
        while True:
            if item is None:
                return jobs, None, True
            if isinstance(item, threading.Event):
                return jobs, item, False
            jobs.append(item)
            if len(jobs) >= BATCH:
                return jobs, None, False
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return jobs, None, False

    def _run_jobs(self, jobs: list[Job]) -> None:
        try:
            with self._db.writer() as s:
                for j in jobs:
                    j(s)
            self.done += len(jobs)
        except Exception:  # noqa: BLE001 - writer thread: log, retry one by one
            _log.exception("recording write failed; retrying the jobs one by one")
            for j in jobs:
                try:
                    with self._db.writer() as s:
                        j(s)
                except Exception:  # noqa: BLE001 - writer thread: drop this one write, go on
                    _log.exception("dropped one recording write")
