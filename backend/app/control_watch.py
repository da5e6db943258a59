"""Supervision of the control process: notice at once when it ends, say so, and start a new
one with back-off (layer: backend app).

The control process keeps the patient safe by itself (``../shared/design/SAFETY.md``); this is
the service's side. :class:`ControlWatch` owns the current
:class:`~backend.control.ControlClient` and a thread that waits on the process's sentinel (a
file descriptor the kernel makes ready the moment the process ends, ``kill -9`` included; no
polling). When it ends unexpectedly the watch, within the same wake-up:

1. records the link as lost (:class:`RobotLink`: ``/api/health`` answers 503 with its words,
   the live stream marks the robot state stale),
2. tells its listeners (the robot port latches an alarm, the session machine aborts the
   session that held the robot),
3. waits the back-off (:class:`RestartBackoff`: 1 s, 2 s, 4 s … up to a cap, reset once a
   process ran stably), and starts a new control process. A new process starts as every
   control process does: motors disarmed with zero gains, calibration not confirmed.

A new process that fails to start counts as another failure and is tried again after the next
back-off. Nothing here is in the safety path: it only brings the service back.
"""

from __future__ import annotations

import enum
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import wait
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the control package is imported only when a watch is built
    from backend.control import ControlClient, ControlConfig

__all__ = ["ControlWatch", "LinkState", "RestartBackoff", "RobotLink", "exit_words"]

_log = logging.getLogger(__name__)

_RETIRE_TIMEOUT_S = 2.0
_JOIN_S = 45.0
"""How long :meth:`ControlWatch.stop` waits for a start in progress (a start waits ≤ 30 s)."""


class LinkState(enum.StrEnum):
    """The service's link to the control process."""

    OK = "ok"
    """A control process runs."""
    BACKOFF = "backoff"
    """It stopped unexpectedly; a new one is started after the back-off."""
    RESTARTING = "restarting"
    """A new control process is starting."""
    STOPPED = "stopped"
    """The service stopped it (shutting down)."""
    DISABLED = "disabled"
    """This installation has no robot."""


DEGRADED_STATES = frozenset({LinkState.BACKOFF, LinkState.RESTARTING, LinkState.STOPPED})
"""The link states in which the service is degraded (``/api/health`` answers 503)."""


@dataclass(frozen=True, slots=True)
class RobotLink:
    """The state of the link to the control process (a value; :meth:`ControlWatch.link`).

    Attributes:
        state: see :class:`LinkState`.
        failures: unexpected ends in a row (reset once a process ran stably).
        restarts: new control processes started since the service started.
        cause: the last unexpected end, for people (e.g. "killed by signal 9 (SIGKILL)").
        lost_at_s: when it was noticed (monotonic s), or None.
        restart_at_s: when the next start is due (monotonic s; BACKOFF only).
    """

    state: LinkState
    failures: int = 0
    restarts: int = 0
    cause: str | None = None
    lost_at_s: float | None = None
    restart_at_s: float | None = None

    @property
    def up(self) -> bool:
        """A control process runs."""
        return self.state is LinkState.OK

    @property
    def degraded(self) -> bool:
        """The service cannot control the robot now although it has one."""
        return self.state in DEGRADED_STATES

    def restart_in_s(self, now_s: float) -> float | None:
        """Seconds until the next start (BACKOFF), else None."""
        if self.state is not LinkState.BACKOFF or self.restart_at_s is None:
            return None
        return max(0.0, self.restart_at_s - now_s)

    def reason(self, now_s: float) -> str:
        """What is going on, for people (the health answer, the live stream, a 503)."""
        if self.state is LinkState.DISABLED:
            return "the robot is disabled in this installation"
        if self.state is LinkState.STOPPED:
            return "the control process was stopped: the service is shutting down"
        failures = f"{self.failures} failure{'s' if self.failures != 1 else ''}"
        if self.state is LinkState.BACKOFF:
            wait_s = self.restart_in_s(now_s) or 0.0
            return (
                f"the control process {self.cause}; restarting in {wait_s:.0f} s after {failures}"
            )
        if self.state is LinkState.RESTARTING:
            return f"the control process {self.cause}; a new one is starting (after {failures})"
        if self.restarts:
            return (
                f"the control process runs (restarted {self.restarts} time"
                f"{'s' if self.restarts != 1 else ''}; the last one {self.cause})"
            )
        return "the control process runs"


def exit_words(exitcode: int | None) -> str:
    """How a process ended, for people: ``stopped unexpectedly (killed by signal 9, SIGKILL)``."""
    if exitcode is None:
        return "stopped unexpectedly"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "an unknown signal"
        return f"stopped unexpectedly (killed by signal {-exitcode}, {name})"
    if exitcode == 0:
        return "stopped unexpectedly (it exited by itself)"
    return f"stopped unexpectedly (it exited with code {exitcode})"


@dataclass(slots=True)
class RestartBackoff:
    """Exponential back-off between restarts: ``first_delay_s · 2^(n−1)`` for the n-th failure
    in a row, at most ``max_delay_s``; a process that ran ``stable_s`` resets the count."""

    first_delay_s: float
    max_delay_s: float
    stable_s: float
    failures: int = 0

    def __post_init__(self) -> None:
        if not (0 < self.first_delay_s <= self.max_delay_s) or self.stable_s <= 0:
            raise ValueError(
                "back-off needs 0 < first_delay_s <= max_delay_s and stable_s > 0, got "
                f"{self.first_delay_s}, {self.max_delay_s}, {self.stable_s}"
            )

    def failed(self, ran_s: float) -> float:
        """Count a failure of a process that ran ``ran_s`` seconds; returns the delay (s)."""
        if ran_s >= self.stable_s:
            self.failures = 0
        self.failures += 1
        return float(min(self.max_delay_s, self.first_delay_s * 2.0 ** (self.failures - 1)))


Listener = Callable[[RobotLink], None]


class ControlWatch:
    """The current control process, watched (see the module docstring).

    Args:
        config: the control configuration every process is started with.
        backoff: the restart back-off.
        make_client: builds a (not started) client; tests may give their own.
    """

    def __init__(
        self,
        config: ControlConfig,
        backoff: RestartBackoff,
        *,
        make_client: Callable[[ControlConfig], ControlClient] | None = None,
    ) -> None:
        from backend.control import ControlClient
        from backend.control.estop_flag import EStopFlag

        self._config = config
        self._backoff = backoff
        self.estop_flag = EStopFlag()
        """The control processes' shared e-stop flag, one for all of them (the e-stop gate
        sets it; lock-free, so a control process killed mid-read cannot wedge it)."""
        if make_client is None:
            flag = self.estop_flag

            def make_client(cfg: ControlConfig) -> ControlClient:
                return ControlClient(cfg, estop_flag=flag)

        self._make_client = make_client
        self._client: ControlClient = self._make_client(config)
        self._link = RobotLink(LinkState.STOPPED)
        self._listeners: list[Listener] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self._started_at_s = 0.0

    @property
    def client(self) -> ControlClient:
        """The current client (a dead one until its successor runs)."""
        return self._client

    def link(self) -> RobotLink:
        """The link's state now."""
        return self._link

    def listen(self, listener: Listener) -> None:
        """Call ``listener`` with the link each time the control process ends unexpectedly
        (in the watch thread, before the back-off; it must not block for long)."""
        self._listeners.append(listener)

    def start(self) -> None:
        """Start the first control process and the watch.

        Raises:
            ControlProcessError: the first process did not start (the service does not start).
        """
        self._client.start()
        self._started_at_s = time.monotonic()
        self._link = RobotLink(LinkState.OK)
        self._thread = threading.Thread(target=self._run, name="control-watch", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the watch, then the current control process (its own stop path: safe state)."""
        self._stopping.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(_JOIN_S)
        self._link = replace(self._link, state=LinkState.STOPPED, restart_at_s=None)
        self._client.stop()
        os.close(self._wake_r)
        os.close(self._wake_w)

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        while not self._stopping.is_set():
            client = self._client
            sentinel = client.sentinel
            if sentinel is None:  # an in-process loop: nothing to watch
                return
            wait([sentinel, self._wake_r])
            if self._stopping.is_set():
                return
            self._lost(client)
            if not self._restart():
                return

    def _lost(self, client: ControlClient) -> None:
        now = time.monotonic()
        cause = exit_words(client.reap())  # the sentinel is ready: the process is ending
        delay_s = self._backoff.failed(now - self._started_at_s)
        self._link = RobotLink(
            LinkState.BACKOFF,
            failures=self._backoff.failures,
            restarts=self._link.restarts,
            cause=cause,
            lost_at_s=now,
            restart_at_s=now + delay_s,
        )
        _log.error("%s (pid %s)", self._link.reason(now), client.pid)
        for listener in self._listeners:
            try:
                listener(self._link)
            except Exception:  # noqa: BLE001 - one listener's bug must not stop the restart
                _log.exception("a listener of the control link failed")
        client.stop(timeout_s=_RETIRE_TIMEOUT_S)  # close its queues; its last state stays

    def _restart(self) -> bool:
        """Wait the back-off, start a new process (again after each failed start); returns
        False when the service stops meanwhile."""
        while True:
            link = self._link
            if self._stopping.wait(link.restart_in_s(time.monotonic()) or 0.0):
                return False
            self._link = replace(link, state=LinkState.RESTARTING, restart_at_s=None)
            from backend.control import ControlProcessError

            client = self._make_client(self._config)
            try:
                client.start()
            except ControlProcessError as exc:
                now = time.monotonic()
                delay_s = self._backoff.failed(0.0)
                self._link = replace(
                    link,
                    state=LinkState.BACKOFF,
                    failures=self._backoff.failures,
                    cause=f"did not start again ({exc})",
                    restart_at_s=now + delay_s,
                )
                _log.error("%s", self._link.reason(now))
                continue
            if self._stopping.is_set():
                client.stop()
                return False
            self._client = client
            self._started_at_s = time.monotonic()
            self._link = replace(
                link, state=LinkState.OK, restarts=link.restarts + 1, restart_at_s=None
            )
            _log.warning(
                "a new control process runs (pid %s): motors disarmed, calibration not confirmed",
                client.pid,
            )
            return True
