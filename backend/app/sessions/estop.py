"""The software e-stop from the service (layer: backend app).

:meth:`EStops.now` sends it at once — no lock, no database, no wait: the routes call it on
the event loop before anything else, so a busy service does not delay it; the control process
acts at its next cycle start (a shared flag beside the queued command). :meth:`EStops.abort`
then waits a moment for the control process to report the safe state and its e-stop fault,
and stops the session that holds the robot (``stopped``: it resumes in place once the alarm
is acknowledged and the arm armed again; :data:`.state.STOP_OR_ABORT`).
"""

from __future__ import annotations

import logging
import time
import uuid
from typing import TYPE_CHECKING

from backend.app.robot import EventKind, FaultCode
from backend.app.sessions.bridge import ControlBridge
from backend.app.sessions.state import Interruption

if TYPE_CHECKING:
    from backend.app.sessions.machine import SessionMachine

__all__ = ["EStops"]

_log = logging.getLogger(__name__)

_POLL_S = 0.01


class EStops:
    """:meth:`now` and :meth:`abort` (see the module docstring)."""

    def __init__(self, machine: SessionMachine, bridge: ControlBridge) -> None:
        self._machine = machine
        self._bridge = bridge
        self._robot = bridge.robot

    def now(self, *, actor: str) -> float:
        """See :meth:`backend.app.sessions.SessionManager.estop_now`."""
        c = self._machine.current
        t_sent = time.monotonic()
        self._robot.estop(c.token if c else "", f"service: {actor}")
        self._machine.estop_sent_s = t_sent
        return t_sent

    def abort(
        self,
        session_id: uuid.UUID | None,
        *,
        actor: str,
        user_id: uuid.UUID,
        sent_at_s: float | None = None,
    ) -> bool:
        """See :meth:`backend.app.sessions.SessionManager.estop`."""
        if sent_at_s is None:
            sent_at_s = self.now(actor=actor)
        self._wait_until_disarmed(sent_at_s, timeout_s=0.5)
        m = self._machine
        with m.lock:
            c = m.current
            if c is not None and (session_id is None or c.session_id == session_id):
                try:
                    m.interrupt_locked(
                        c, Interruption.ESTOP, f"e-stop by {actor}", actor=actor, actor_id=user_id
                    )
                finally:
                    m.estop_sent_s = None
                return True
            m.estop_sent_s = None
        return False

    def _wait_until_disarmed(self, t_sent_s: float, *, timeout_s: float) -> None:
        """Give the control process a moment to report the safe state and its e-stop event
        (they come on separate channels), so that the event still belongs to the session
        before it is aborted and the e-stop's answer reflects the arm's real state."""
        deadline = time.monotonic() + timeout_s
        st = self._robot.latest()
        # An e-stop latched before this one was sent gets no second event (one per fault).
        latched_before = (
            st is not None
            and st.t_monotonic_s < t_sent_s
            and any(a.code is FaultCode.ESTOP for a in st.alarms)
        )
        while time.monotonic() < deadline:
            st = self._robot.latest()
            if st is None or not self._robot.available:
                return
            if not st.armed and (
                latched_before
                or any(
                    e.kind is EventKind.FAULT and e.fault is FaultCode.ESTOP
                    for e in self._bridge.events_since(t_sent_s)
                )
            ):
                return
            time.sleep(_POLL_S)
        _log.error(
            "the control process did not report the e-stop within %.1f s (armed: %s)",
            timeout_s,
            None if (st := self._robot.latest()) is None else st.armed,
        )
