"""The outcomes worker: a session's outcome measures, computed once it ends or aborts
(layer: backend app).

One thread, one queue of session ids: the recording is flushed first (the writer has every
chunk), then :func:`backend.app.outcome_measures.store_outcome` computes and stores the
measures, so the patient's history reads them at once. A failure is logged and the next
session is computed (its outcomes can be computed again from the recording).
"""

from __future__ import annotations

import logging
import queue
import threading
import uuid

from backend.app.db import Database
from backend.app.sessions.writer import Writer

__all__ = ["OutcomesWorker"]

_log = logging.getLogger(__name__)


class OutcomesWorker:
    """The outcomes thread (:meth:`start`, :meth:`put`, :meth:`flush`, :meth:`stop`)."""

    def __init__(self, db: Database, writer: Writer) -> None:
        self._db = db
        self._writer = writer
        self._q: queue.Queue[uuid.UUID | threading.Event | None] = queue.Queue()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="session-outcomes", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Compute what is queued, then end the thread."""
        self._q.put(None)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def put(self, session_id: uuid.UUID) -> None:
        """Compute and store the outcome measures of the session (it ended or aborted)."""
        self._q.put(session_id)

    def flush(self, timeout_s: float = 30.0) -> None:
        """Wait until every computation queued before this call is done."""
        done = threading.Event()
        self._q.put(done)
        done.wait(timeout_s)

    def _run(self) -> None:
        from backend.app.outcome_measures import store_outcome

        while True:
            item = self._q.get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            try:
                self._writer.flush(30.0)
                store_outcome(self._db, item)
            except Exception:  # noqa: BLE001 - outcomes worker thread: log and go on
                _log.exception("session %s: outcome measures could not be stored", item)
