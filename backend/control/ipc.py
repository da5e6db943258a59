"""The client of the control process: one class for the service and the tests (layer: backend
control process, client side).

:class:`ControlClient` starts the control process (``multiprocessing``, *spawn* context) or, for
tests, runs the very same loop in a thread of the calling process (``in_process=True``; the
python-can virtual bus is per process, so a test's bus monitor must live there). It sends
:data:`~backend.control.messages.Command` values in and collects what comes out:

- :meth:`ControlClient.latest_state` — the latest :class:`StateSnapshot` (latest value wins),
- :meth:`ControlClient.drain_events` — every :class:`Event` since the last call,
- :meth:`ControlClient.drain_blackbox` — the black-box batches since the last call.

A background drainer thread in the client empties the outgoing queues continuously into
bounded buffers (drop-oldest, counted), so a slow service never fills the queues the loop
writes to; the loop itself only ever writes with ``put_nowait``. One thread at a time reads
the queues (the others read the buffers): a process killed halfway through writing a message
can leave the reader blocked on its missing rest, and that must never block a caller that only
wants the latest state.

:attr:`ControlClient.sentinel` becomes ready when the process ends, however it ends (the
service's supervision waits on it: ``backend.app.control_watch``); :attr:`ControlClient.exitcode`
then says how (negative: the signal that killed it).
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from backend.control.config import ControlConfig
from backend.control.errors import ControlProcessError
from backend.control.estop_flag import EStopFlag, Stopper
from backend.control.loop import Channels, ControlLoop, process_main, run_control
from backend.control.messages import Command, EStop, Event, EventKind, StateSnapshot

__all__ = ["ControlClient"]

_log = logging.getLogger(__name__)

_CMD_QUEUE = 256
_OUT_QUEUE = 512


class ControlClient:
    """Start, talk to and stop the control process.

    Args:
        config: the control configuration (the arm is chosen from ``config.arm``).
        in_process: run the loop in a thread of this process instead of a spawned process
            (tests; the loop's timing then shares this process's GIL).
        max_events / max_blackbox_batches: client-side buffer bounds (drop-oldest).
        start_timeout_s: how long :meth:`start` waits for the loop to run.
        estop_flag: the shared e-stop flag (:class:`~backend.control.estop_flag.EStopFlag`)
            to give the loop, when it must outlive this client (the service's, also set by the
            e-stop gate, :mod:`backend.gate`); default: one of its own.
    """

    def __init__(
        self,
        config: ControlConfig,
        *,
        in_process: bool = False,
        max_events: int = 10_000,
        max_blackbox_batches: int = 1_200,
        start_timeout_s: float = 30.0,
        estop_flag: Any = None,
    ) -> None:
        import multiprocessing

        self.config = config
        self.in_process = in_process
        self._ctx = multiprocessing.get_context("spawn")
        self._start_timeout_s = start_timeout_s
        self._estop_flag = estop_flag
        self._events: collections.deque[Event] = collections.deque(maxlen=max_events)
        self._blackbox: collections.deque[np.ndarray] = collections.deque(
            maxlen=max_blackbox_batches
        )
        self._latest: StateSnapshot | None = None
        self._lock = threading.Lock()
        self._pull_lock = threading.Lock()
        self.events_dropped = 0
        self.blackbox_dropped = 0
        self._channels: Channels | None = None
        self._process: Any = None
        self._thread: threading.Thread | None = None
        self._drainer: threading.Thread | None = None
        self._drain_stop = threading.Event()
        self._thread_error: BaseException | None = None
        self.loop: ControlLoop | None = None
        """In-process mode only: the running loop (its ``arm`` is the simulated arm)."""

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> ControlClient:
        """Start the loop and wait until it runs.

        Raises:
            ControlProcessError: it could not start (the message says why: e.g. a configured
                device e-stop input that cannot be opened), did not start within
                ``start_timeout_s``, or died.
        """
        if self._channels is not None:
            raise ControlProcessError("already started")
        ctx = self._ctx
        ch = Channels(
            commands=ctx.Queue(_CMD_QUEUE),
            snapshots=ctx.Queue(_OUT_QUEUE),
            events=ctx.Queue(_OUT_QUEUE),
            blackbox=ctx.Queue(_OUT_QUEUE),
            ready=ctx.Event(),
            stop=ctx.Event(),
            estop=EStopFlag(ctx) if self._estop_flag is None else self._estop_flag,
            failed=ctx.Event(),
        )
        self._channels = ch
        if self.in_process:
            self._thread = threading.Thread(target=self._run_thread, name="control-loop")
            self._thread.start()
        else:
            self._process = ctx.Process(
                target=process_main, args=(self.config, ch), name="control", daemon=True
            )
            self._process.start()
        self._drainer = threading.Thread(target=self._drain, name="control-drain", daemon=True)
        self._drainer.start()
        ready = ch.ready.wait(self._start_timeout_s)
        if ready and ch.failed.is_set():
            why = self._start_failure()
            self.stop()
            raise ControlProcessError(
                "the control process could not start: "
                + ("; ".join(why) or "no reason given (see its log)")
            )
        if not ready or not self.alive:
            self.stop()
            raise ControlProcessError(
                f"the control loop did not start within {self._start_timeout_s:.0f} s"
                + (f": {self._thread_error!r}" if self._thread_error else "")
            )
        return self

    def _start_failure(self) -> list[str]:
        """Why the loop could not start: its STOPPED event, put just before it set the
        ``failed`` flag (waited for a while: the queue's feeder may still be sending it)."""
        deadline = time.monotonic() + 5.0
        why: list[str] = []
        while not why and time.monotonic() < deadline:
            why = [e.message for e in self.drain_events() if e.kind is EventKind.STOPPED]
            time.sleep(0.01)
        return why

    def _run_thread(self) -> None:
        if self._channels is None:  # set before the thread starts
            raise RuntimeError("the control loop's channels are not set up")

        def keep(loop: ControlLoop) -> None:
            self.loop = loop

        try:
            run_control(self.config, self._channels, on_loop=keep)
        except BaseException as exc:  # noqa: BLE001 - loop thread: record the error for the owner
            self._thread_error = exc
            _log.exception("in-process control loop stopped by an error")

    @property
    def alive(self) -> bool:
        """Whether the loop is running."""
        if self._thread is not None:
            return self._thread.is_alive()
        return self._process is not None and self._process.is_alive()

    @property
    def sentinel(self) -> int | None:
        """A file descriptor that becomes ready when the spawned process ends (for
        ``multiprocessing.connection.wait``); None in-process or before :meth:`start`."""
        if self._process is None:
            return None
        return int(self._process.sentinel)

    @property
    def exitcode(self) -> int | None:
        """The spawned process's exit code once it ended (negative: killed by that signal);
        None while it runs, in-process, or before :meth:`start`."""
        if self._process is None:
            return None
        code = self._process.exitcode
        return None if code is None else int(code)

    def reap(self, timeout_s: float = 1.0) -> int | None:
        """Wait up to ``timeout_s`` for the spawned process to be gone; its :attr:`exitcode`.

        Its sentinel is ready a moment before the kernel reports its exit status (the
        process closes its files first), so the supervision waits here for the code."""
        if self._process is None:
            return None
        self._process.join(timeout_s)
        return self.exitcode

    @property
    def pid(self) -> int | None:
        """The spawned process's id (None in-process or before :meth:`start`)."""
        return None if self._process is None else int(self._process.pid)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the loop (it puts the arm in the safe state) and wait for it."""
        ch = self._channels
        if ch is None:
            return
        ch.stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        elif self._process is not None:
            self._process.join(timeout_s)
            if self._process.is_alive():
                _log.error("control process did not stop in %.0f s: terminating it", timeout_s)
                self._process.terminate()
                self._process.join(2.0)
        time.sleep(0.05)  # let the drainer collect the last events
        self._drain_stop.set()
        if self._drainer is not None:
            self._drainer.join(2.0)
        self._drain_once()
        for q in (ch.commands, ch.snapshots, ch.events, ch.blackbox):
            q.close()
            q.cancel_join_thread()
        self._channels = None

    def __enter__(self) -> ControlClient:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ traffic

    def send(self, command: Command, *, timeout_s: float = 0.5) -> None:
        """Send one command to the loop.

        Raises:
            ControlProcessError: not started, or the command queue stayed full.
        """
        ch = self._channels
        if ch is None:
            raise ControlProcessError("not started")
        if isinstance(command, EStop) and ch.estop is not None:
            ch.estop.set(Stopper.SERVICE)  # acts at the next cycle start, before the queue
        try:
            ch.commands.put(command, timeout=timeout_s)
        except queue.Full as exc:
            raise ControlProcessError("the control process is not taking commands") from exc

    def latest_state(self) -> StateSnapshot | None:
        """The latest state snapshot (``None`` before the first)."""
        self._drain_once()
        with self._lock:
            return self._latest

    def drain_events(self) -> list[Event]:
        """Every event since the last call, in order."""
        self._drain_once()
        with self._lock:
            out = list(self._events)
            self._events.clear()
        return out

    def drain_blackbox(self) -> list[np.ndarray]:
        """Every black-box batch since the last call (structured arrays of ``BLACKBOX_DTYPE``)."""
        self._drain_once()
        with self._lock:
            out = list(self._blackbox)
            self._blackbox.clear()
        return out

    def wait_for(
        self, predicate: Any, *, timeout_s: float = 10.0, poll_s: float = 0.01
    ) -> StateSnapshot:
        """Wait until ``predicate(snapshot)`` is true; return that snapshot.

        Raises:
            TimeoutError: not within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        s: StateSnapshot | None = None
        while time.monotonic() < deadline:
            s = self.latest_state()
            if s is not None and predicate(s):
                return s
            if not self.alive:
                raise ControlProcessError("the control loop is not running")
            time.sleep(poll_s)
        raise TimeoutError(f"condition not met within {timeout_s} s; last state {s}")

    # ------------------------------------------------------------------ drainer

    def _drain(self) -> None:
        while not self._drain_stop.is_set():
            if not self._drain_once():
                time.sleep(0.005)

    def _drain_once(self) -> bool:
        ch = self._channels
        if ch is None or not self._pull_lock.acquire(blocking=False):
            return False  # another thread is reading the queues: the buffers are current
        try:
            got = False
            got |= self._pull(ch.snapshots, self._keep_latest)
            got |= self._pull(ch.events, self._keep_event)
            got |= self._pull(ch.blackbox, self._keep_batch)
            return got
        finally:
            self._pull_lock.release()

    def _pull(self, q: Any, keep: Any) -> bool:
        got = False
        for _ in range(1000):
            try:
                item = q.get_nowait()
            except (queue.Empty, OSError, ValueError, EOFError):
                break
            with self._lock:
                keep(item)
            got = True
        return got

    def _keep_latest(self, s: StateSnapshot) -> None:
        self._latest = s

    def _keep_event(self, e: Event) -> None:
        if len(self._events) == self._events.maxlen:
            self.events_dropped += 1
        self._events.append(e)

    def _keep_batch(self, b: np.ndarray) -> None:
        if len(self._blackbox) == self._blackbox.maxlen:
            self.blackbox_dropped += 1
        self._blackbox.append(b)
