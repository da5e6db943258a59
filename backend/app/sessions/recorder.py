"""The recording of the session that holds the robot: black-box chunks and control events
(layer: backend app).

The control process's black-box batches are chunked per ``chunk_period_s``
(:class:`backend.app.recording.Chunker`), compressed and queued to the writer thread; its
events become the session's ``control`` events. A gap in the cycle counter between two chunks
is counted (``dropped_gaps``): the recording says where it is incomplete.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.app.db.models import RecordingChunk, SessionEvent
from backend.app.recording import CODEC_ID, Chunker, encode_chunk
from backend.app.robot import RobotEvent
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.writer import Writer

__all__ = ["NO_RECORDING", "Recorder", "Recording", "recording_stats", "require_recording"]


@dataclass
class Recording:
    """The recording state of one session."""

    chunker: Chunker
    samples: int = 0
    chunks: int = 0
    dropped_gaps: int = 0
    last_cycle: int | None = None

    def chunk(self, session_id: uuid.UUID, rows: NDArray[np.void]) -> RecordingChunk | None:
        """The next stored chunk of ``rows`` (None for no rows), counting a cycle gap."""
        if len(rows) == 0:
            return None
        cycles = rows["cycle"].astype(np.int64)
        if self.last_cycle is not None and int(cycles[0]) != self.last_cycle + 1:
            self.dropped_gaps += 1
        self.last_cycle = int(cycles[-1])
        seq = self.chunks
        self.chunks += 1
        self.samples += len(rows)
        return RecordingChunk(
            session_id=session_id,
            seq=seq,
            n_samples=len(rows),
            first_cycle=int(cycles[0]),
            t0_monotonic_s=float(rows["t_monotonic_s"][0]),
            codec=CODEC_ID,
            data=encode_chunk(rows),
        )


class Recorder:
    """Hands a session's black box and events to the writer (thread-safe).

    Args:
        writer: the writer thread.
        drain_blackbox: the black-box batches since the last call (the robot port's).
    """

    def __init__(
        self, writer: Writer, drain_blackbox: Callable[[], list[NDArray[np.void]]]
    ) -> None:
        self._writer = writer
        self._drain = drain_blackbox
        self._lock = threading.Lock()

    def drain(self, session_id: uuid.UUID | None, recording: Recording | None) -> None:
        """Take the black-box batches and chunk them into ``recording`` (None: no session
        records them; dropped). Drained and chunked under one lock: in order."""
        with self._lock:
            for batch in self._drain():
                if session_id is not None and recording is not None:
                    for rows in recording.chunker.add(batch):
                        self._queue(session_id, recording, rows)

    def finish(self, session_id: uuid.UUID, recording: Recording) -> None:
        """Drain, then queue what the chunker still holds (the session stops recording)."""
        self.drain(session_id, recording)
        with self._lock:
            self._queue(session_id, recording, recording.chunker.flush())

    def events(self, session_id: uuid.UUID, events: list[RobotEvent]) -> None:
        """Queue the control process's events as the session's events."""
        rows = [
            SessionEvent(
                session_id=session_id,
                source="control",
                kind=e.kind.value,
                t_monotonic_s=e.t_monotonic_s,
                message=e.message[:1000],
            )
            for e in events
        ]
        if rows:
            self._writer.put(lambda s: s.add_all(rows))

    def _queue(self, session_id: uuid.UUID, recording: Recording, rows: NDArray[np.void]) -> None:
        chunk = recording.chunk(session_id, rows)
        if chunk is not None:
            self._writer.put(lambda s: s.add(chunk))


def recording_stats(db: Session, session_id: uuid.UUID) -> tuple[int, int]:
    """(chunks, samples) stored for a session."""
    n, total = db.execute(
        select(func.count(), func.coalesce(func.sum(RecordingChunk.n_samples), 0)).where(
            RecordingChunk.session_id == session_id
        )
    ).one()
    return int(n), int(total)


NO_RECORDING = (
    "no recording yet: this session has no recorded samples (the arm records once the "
    "session is calibrated)"
)
"""The answer to an export of a session without samples."""


def require_recording(db: Session, session_id: uuid.UUID) -> None:
    """Raises :class:`SessionConflictError` (409) when the session has no recorded sample."""
    if recording_stats(db, session_id)[1] == 0:
        raise SessionConflictError(NO_RECORDING)
