"""Validation experiments on the simulated rig, run by the service (layer: backend app).

Each run executes :func:`backend.validation.run_protocol` in its **own process** (the run is
CPU-bound Python: in the service's process it would take the interpreter from the requests and
from the control-lease heartbeats). Progress comes back over a queue; cancelling sets an event
the runner polls every control cycle (the simulated arm then goes to the safe state and the
finished tests are kept). Runs live in ``data_dir/validation/<id>/`` (the runner's own files
plus ``service.json``), so a cancelled or interrupted run can be resumed, also after a restart.
One run at a time, and none while a therapy session holds the robot.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import multiprocessing
import queue
import threading
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_log = logging.getLogger(__name__)


class ValidationConflictError(Exception):
    """The run cannot be started, resumed or reported now (409); the message says why."""


@dataclass
class RunState:
    """What the service knows of one run."""

    id: str
    preset: str
    protocol: dict[str, Any]
    created_at: str
    created_by: str
    status: str = "queued"  # queued, running, complete, cancelled, incomplete, failed
    error: str | None = None
    progress: dict[str, Any] = field(default_factory=dict)


def _worker(
    run_dir: str, protocol_json: dict[str, Any], preset: str, progress_q: Any, cancel: Any
) -> None:
    """Entry point of the run's process."""
    from backend.validation import (
        SimPreset,
        SimRig,
        ValidationProtocol,
        run_protocol,
        sim_rig_config,
    )

    def report(p: Any) -> None:
        with contextlib.suppress(queue.Full):
            progress_q.put_nowait(
                {
                    "kind": "progress",
                    "test": p.test.number,
                    "test_position": p.test_position,
                    "tests_to_run": p.tests_to_run,
                    "stops_done": p.stops_done,
                    "stops_total": p.stops_total,
                    "rig_time_s": p.rig_time_s,
                    "wall_time_s": p.wall_time_s,
                }
            )

    try:
        rig = SimRig(sim_rig_config(SimPreset(preset)), description=preset)
        try:
            result = run_protocol(
                ValidationProtocol.from_json(protocol_json),
                rig,
                run_dir=Path(run_dir),
                progress=report,
                cancel=cancel.is_set,
                metadata={"rig": f"simulated ({preset})", "started_by": "service"},
            )
        finally:
            rig.close()
        progress_q.put({"kind": "done", "status": str(result.status)})
    except Exception as exc:  # noqa: BLE001 - reported to the service, which shows it
        progress_q.put(
            {"kind": "done", "status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        )


class ValidationRuns:
    """The service's validation runs."""

    def __init__(self, root: Path) -> None:
        self._root = root
        self._lock = threading.Lock()
        self._runs: dict[str, RunState] = {}
        self._active: tuple[str, Any, Any, Any] | None = None  # id, process, queue, cancel
        self._ctx = multiprocessing.get_context("spawn")
        self._load()

    # ------------------------------------------------------------------ queries

    def list(self) -> list[RunState]:
        with self._lock:
            self._poll_locked()
            return sorted(self._runs.values(), key=lambda r: r.created_at, reverse=True)

    def get(self, run_id: str) -> RunState | None:
        with self._lock:
            self._poll_locked()
            return self._runs.get(run_id)

    def run_dir(self, run_id: str) -> Path:
        return self._root / run_id

    @property
    def busy(self) -> bool:
        with self._lock:
            self._poll_locked()
            return self._active is not None

    # ------------------------------------------------------------------ actions

    def start(self, *, preset: str, protocol: dict[str, Any], user: str) -> RunState:
        run_id = uuid.uuid4().hex[:12]
        state = RunState(
            id=run_id,
            preset=preset,
            protocol=protocol,
            created_at=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            created_by=user,
        )
        with self._lock:
            self._poll_locked()
            self._refuse_if_busy_locked()
            self.run_dir(run_id).mkdir(parents=True)
            self._runs[run_id] = state
            self._save_locked(state)
            self._launch_locked(state)
        return state

    def resume(self, run_id: str) -> RunState:
        with self._lock:
            self._poll_locked()
            state = self._runs[run_id]
            if state.status == "complete":
                raise ValidationConflictError("this run is complete: nothing to resume")
            self._refuse_if_busy_locked()
            self._launch_locked(state)
            return state

    def cancel(self, run_id: str) -> RunState:
        with self._lock:
            self._poll_locked()
            state = self._runs[run_id]
            if self._active is None or self._active[0] != run_id:
                raise ValidationConflictError(f"this run is not running (it is {state.status})")
            self._active[3].set()
            state.status = "cancelling"
            return state

    def stop(self) -> None:
        """Cancel a running run (the service stops); its finished tests are kept."""
        with self._lock:
            active = self._active
        if active is None:
            return
        active[3].set()
        active[1].join(30)
        if active[1].is_alive():
            active[1].kill()
        with self._lock:
            self._poll_locked()

    # ------------------------------------------------------------------ internals

    def _refuse_if_busy_locked(self) -> None:
        if self._active is not None:
            raise ValidationConflictError(
                f"run {self._active[0]} is running: one validation run at a time"
            )

    def _launch_locked(self, state: RunState) -> None:
        q = self._ctx.Queue(1000)
        cancel = self._ctx.Event()
        proc = self._ctx.Process(
            target=_worker,
            args=(str(self.run_dir(state.id)), state.protocol, state.preset, q, cancel),
            name=f"validation-{state.id}",
            daemon=True,
        )
        proc.start()
        self._active = (state.id, proc, q, cancel)
        state.status, state.error, state.progress = "running", None, {}
        self._save_locked(state)
        threading.Thread(
            target=self._reap, args=(proc,), name=f"reap-{state.id}", daemon=True
        ).start()

    def _reap(self, proc: Any) -> None:
        """Wait for the run's process to end and collect it (no zombie is left, whether it
        finished, was cancelled or died), reading its queue meanwhile so that a full queue
        cannot keep it from exiting."""
        while proc.is_alive():
            proc.join(0.5)
            with self._lock:
                if self._active is not None and self._active[1] is proc:
                    self._poll_locked()
        proc.join()
        with self._lock:
            if self._active is not None and self._active[1] is proc:
                self._poll_locked()

    def _poll_locked(self) -> None:
        if self._active is None:
            return
        run_id, proc, q, _cancel = self._active
        state = self._runs[run_id]
        done: dict[str, Any] | None = None
        while True:
            try:
                msg = q.get_nowait()
            except queue.Empty:
                break
            if msg["kind"] == "progress":
                p = dict(msg)
                share = p["stops_done"] / max(1, p["stops_total"])
                p["eta_s"] = p["wall_time_s"] * (1 - share) / share if share > 0 else None
                state.progress = p
            else:
                done = msg
        if done is None and not proc.is_alive():
            done = {"status": "failed", "error": f"the run's process ended ({proc.exitcode})"}
        if done is not None:
            state.status = str(done["status"])
            state.error = done.get("error")
            self._active = None
            self._save_locked(state)
            _log.info("validation run %s: %s", run_id, state.status)

    def _save_locked(self, state: RunState) -> None:
        path = self.run_dir(state.id) / "service.json"
        path.write_text(json.dumps(state.__dict__, indent=1))

    def _load(self) -> None:
        if not self._root.is_dir():
            return
        for path in self._root.glob("*/service.json"):
            try:
                data = json.loads(path.read_text())
                state = RunState(**data)
            except (ValueError, TypeError) as exc:
                _log.warning("skipping %s: %s", path, exc)
                continue
            if state.status in ("queued", "running", "cancelling"):
                state.status = "interrupted"  # the service stopped during the run
            self._runs[state.id] = state
