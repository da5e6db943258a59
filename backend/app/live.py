"""Live state over WebSockets: one producer, one bounded drop-oldest queue and one sender task
per client (layer: backend app).

The producer samples the robot's latest state at ``live_rate_hz`` (50 Hz default), encodes one
JSON message per tick and offers it to every subscribed client's queue; a full queue drops its
oldest message (counted), so a slow client gets the latest state and never an ever-growing
queue, and cannot slow the others.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
import uuid
from dataclasses import dataclass, field

from backend.app.exercise_runs import status_json
from backend.app.robot import RobotLink, RobotPort, RobotState
from backend.app.sessions import SessionManager
from backend.app.settings import Settings

__all__ = ["LiveClient", "LiveHub", "state_message"]

_log = logging.getLogger(__name__)

QUEUE_SIZE = 4


@dataclass(eq=False)
class LiveClient:
    """One subscriber: its session and its bounded queue."""

    session_id: uuid.UUID
    queue: asyncio.Queue[str] = field(default_factory=lambda: asyncio.Queue(QUEUE_SIZE))
    dropped: int = 0

    def offer(self, message: str) -> None:
        """Queue ``message``, dropping the oldest when full."""
        while True:
            try:
                self.queue.put_nowait(message)
                return
            except asyncio.QueueFull:
                with contextlib.suppress(asyncio.QueueEmpty):
                    self.queue.get_nowait()
                    self.dropped += 1


def state_message(
    st: RobotState | None,
    *,
    session_id: uuid.UUID,
    session_state: str | None,
    seq: int,
    link: RobotLink | None = None,
) -> str:
    """The JSON text of one live message (see README: live stream). ``exercise`` is the
    running exercise's status (``backend.app.exercise_runs.status_json``) or null.
    ``robot_link`` is the link to the control process (``state`` ok / backoff / restarting /
    stopped / disabled and its ``reason``); while it is down ``robot.stale`` is true and
    ``robot.armed`` false (the last state of a process that has ended)."""
    now = time.monotonic()
    base: dict[str, object] = {
        "type": "state",
        "seq": seq,
        "t_server_s": time.time(),
        "session_id": str(session_id),
        "session_state": session_state,
        "controls_robot": session_state is not None,
        "robot_link": None
        if link is None
        else {"state": str(link.state), "up": link.up, "reason": link.reason(now)},
    }
    if st is None:
        base["robot"] = None
        base["exercise"] = None
        return json.dumps(base)
    base["exercise"] = None if st.exercise is None else status_json(st.exercise)
    base["robot"] = {
        "t_monotonic_s": st.t_monotonic_s,
        "cycle": st.cycle,
        "q_rad": st.q_rad,
        "qd_rad_per_s": st.qd_rad_per_s,
        "tau_nm": st.tau_nm,
        "p_m": st.p_m,
        "force_n": st.force_n,
        "kp_nm_per_rad": st.kp_nm_per_rad,
        "kd_nms_per_rad": st.kd_nms_per_rad,
        "commanded_k_n_per_m": st.commanded_k_n_per_m,
        "mode": st.mode,
        "ramp_progress": st.ramp_progress,
        "armed": st.armed,
        "calibrated": st.calibrated,
        "alarms": [{"code": a.code, "message": a.message} for a in st.alarms],
        "simulated": st.simulated,
        "loop_rate_hz": st.loop_rate_hz,
        "device_estop": st.device_estop,
        "stale": st.stale,
    }
    return json.dumps(base)


class LiveHub:
    """The producer task and the set of clients."""

    def __init__(self, settings: Settings, robot: RobotPort, sessions: SessionManager) -> None:
        self._period_s = 1.0 / settings.live_rate_hz
        self._robot = robot
        self._sessions = sessions
        self._clients: set[LiveClient] = set()
        self._task: asyncio.Task[None] | None = None
        self.ticks = 0

    async def start(self) -> None:
        self._task = asyncio.create_task(self._produce(), name="live-producer")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def subscribe(self, session_id: uuid.UUID) -> LiveClient:
        c = LiveClient(session_id)
        self._clients.add(c)
        return c

    def unsubscribe(self, client: LiveClient) -> None:
        self._clients.discard(client)

    @property
    def client_count(self) -> int:
        return len(self._clients)

    async def _produce(self) -> None:
        loop = asyncio.get_running_loop()
        next_due = loop.time()
        while True:
            next_due += self._period_s
            try:
                self._tick()
            except Exception:  # noqa: BLE001 - periodic producer: log the failed tick and go on
                _log.exception("live producer tick failed (continuing)")
            delay = next_due - loop.time()
            if delay < -self._period_s:
                next_due = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def _tick(self) -> None:
        if not self._clients:
            return
        self.ticks += 1
        st = self._robot.latest()
        link = self._robot.link()
        ctl = self._sessions.control()
        last = self._sessions.last_holder()
        cache: dict[uuid.UUID, str] = {}
        for c in list(self._clients):
            msg = cache.get(c.session_id)
            if msg is None:
                holds = ctl is not None and ctl.session_id == c.session_id
                msg = state_message(
                    st if holds or c.session_id == last else None,
                    session_id=c.session_id,
                    session_state=str(ctl.state) if holds and ctl else None,
                    seq=self.ticks,
                    link=link,
                )
                cache[c.session_id] = msg
            c.offer(msg)
