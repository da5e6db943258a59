"""The live 3D view wired into the service (layer: backend app; the only module of the service
that imports :mod:`backend.viewer`).

:class:`ServiceViewer` owns the viewer's :class:`~backend.viewer.ConnectionRegistry`, its
:class:`~backend.viewer.ViewerProxy` (mounted at ``/viewer`` by :func:`backend.app.main.create_app`)
and, between :meth:`ServiceViewer.start` and :meth:`ServiceViewer.stop` (called by the lifespan),
the loopback :class:`~backend.viewer.ViewerService` and the simulated patient's hand.

The callbacks it gives the viewer:

- ``get_state``: the control process's latest state plus the session holding the robot (or the
  one that held it last), its prescription and the running exercise (its targets and paths
  built once per spec with :func:`backend.exercises.exercise_geometry`, cached), as a
  :class:`~backend.viewer.ViewerState`. The
  prescription is read from the database once per (session, version) and cached; an unchanged
  state is returned as the same object (the render thread then skips the frame), and so is
  the last one while no viewer is connected (the view costs next to nothing unwatched).
- ``holds_control``: the principal's credential holds the control lease (the client that
  calibrated the session; another log-in of the same therapist only views).
- ``apply_prescription``: :func:`backend.app.services.prescriptions.change_session_prescription`,
  the function behind ``POST /api/sessions/{id}/prescription``; what it refuses is shown with
  :func:`backend.app.api.errors.message_of` (the same words as the REST answer).
- ``estop``: :meth:`backend.app.sessions.SessionManager.estop` for any authenticated viewer
  (as ``POST /api/robot/estop``), audited with the user. The Esc key inside the view posts
  that route itself (the proxy adds ``esc_estop.js`` to viser's page).
- ``set_hand_target`` (simulated arm only): :class:`VirtualHand`, a spring-damper pulling the
  endpoint towards the dragged target through the session's external-force path.

The view is never in the safety path (SAFETY.md): every action goes through the session
manager to the control process, which enforces every limit itself.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from fastapi import HTTPException
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

from backend.app import audit
from backend.app.api.errors import DOMAIN_ERRORS, message_of
from backend.app.db.models import Patient, Prescription, SessionState, TherapySession
from backend.app.deps import COOKIE_NAME, authenticate
from backend.app.principals import Principal, may_control
from backend.app.robot import FaultCode, RobotState, RobotUnavailableError
from backend.app.schemas.clinical import SessionPrescriptionCreate
from backend.app.services.prescriptions import change_session_prescription
from backend.app.sessions import SessionConflictError
from backend.app.settings import Settings
from backend.control.messages import ExerciseStatus
from backend.exercises import ExerciseError, ExerciseSpec, exercise_geometry
from backend.stiffness import Method
from backend.viewer import (
    ESC_ESTOP_SCRIPT_NAME,
    ApplyResult,
    ConnectionRegistry,
    ExerciseView,
    PrescriptionRequest,
    ViewerProxy,
    ViewerService,
    ViewerState,
    esc_estop_script,
)
from backend.viewer import SessionState as ViewSessionState
from hardware.arm import ArmGeometry, jacobian

if TYPE_CHECKING:
    from backend.app.context import AppContext
    from backend.app.robot import RobotPort
    from backend.app.sessions import SessionManager

__all__ = ["HAND_FORCE_MAX_N", "ExerciseGeometryCache", "ServiceViewer", "VirtualHand"]

_log = logging.getLogger(__name__)

#: The simulated hand's spring and damper, and its largest force (before the session's caps).
HAND_K_N_PER_M = 400.0
HAND_B_NS_PER_M = 15.0
HAND_FORCE_MAX_N = 30.0
HAND_SPEED_M_PER_S = 0.25
HAND_RELEASE_S = 0.5
#: Share of the session's force cap the hand may use (the control process faults at the cap).
_HAND_CAP_SHARE = 0.8
_CACHE_MAX = 16
ROBOT_ESTOP_PATH = "/api/robot/estop"
"""The robot-wide software e-stop route (``backend.app.api.routes.robot``), posted by the
view's Esc key."""


@dataclass(frozen=True, slots=True)
class _Rx:
    """What the view draws of a stored prescription (SI, base frame)."""

    q0_rad: np.ndarray
    k_target_n_per_m: np.ndarray
    k_achieved_n_per_m: np.ndarray | None
    method: Method
    d_m: np.ndarray
    force_max_n: float | None
    """The patient's force cap, N (None: the clinic's)."""


def _rx_of(rx: Prescription, patient: Patient | None) -> _Rx:
    req, res = rx.request, rx.result
    achieved = res.get("achieved_k_n_per_m")
    k_ach = None
    if achieved is not None and all(v is not None for row in achieved for v in row):
        k_ach = np.array(achieved, dtype=np.float64)
    return _Rx(
        q0_rad=np.array(req["q_rad"], dtype=np.float64),
        k_target_n_per_m=np.array(res["target_k_n_per_m"], dtype=np.float64),
        k_achieved_n_per_m=k_ach,
        method=Method(req["method"]),
        d_m=np.array(req["displacement_m"], dtype=np.float64),
        force_max_n=None if patient is None else patient.force_max_n,
    )


@dataclass(frozen=True, slots=True)
class _Geometry:
    """What is drawn of an exercise spec (base frame, metres)."""

    targets_m: np.ndarray
    paths_m: tuple[np.ndarray, ...]


class ExerciseGeometryCache:
    """The drawn targets and paths per exercise spec, built once each with
    ``exercise_geometry(spec.build(lambda x, y: True))`` (the control process has already
    checked the workspace; a spec that cannot be built draws nothing but its progress)."""

    def __init__(self, max_entries: int = _CACHE_MAX) -> None:
        self._max = max_entries
        self._cache: dict[ExerciseSpec, _Geometry] = {}
        self._lock = threading.Lock()
        self._warned: set[ExerciseSpec] = set()  # once per exercise, not 40 times a second

    def get(self, spec: ExerciseSpec) -> _Geometry:
        with self._lock:
            hit = self._cache.get(spec)
        if hit is not None:
            return hit
        try:
            geo = exercise_geometry(spec.build(lambda x, y: True))
            targets = np.array(geo["targets_m"], dtype=np.float64).reshape(-1, 2)
            paths_raw = geo["paths_m"]
            paths = tuple(
                np.array(p, dtype=np.float64).reshape(-1, 2)
                for p in (paths_raw if isinstance(paths_raw, list) else [])
            )
            value = _Geometry(targets, tuple(p for p in paths if p.shape[0] >= 2))
        except ExerciseError:
            _log.exception("viewer: the exercise geometry could not be built")
            value = _Geometry(np.zeros((0, 2)), ())
        with self._lock:
            if len(self._cache) >= self._max:
                self._cache.clear()
            self._cache[spec] = value
        return value

    def view(self, status: ExerciseStatus) -> ExerciseView | None:
        """The view's value of ``status`` (the control process's ExerciseStatus); None when it
        holds a non-finite number (the frame is drawn without the exercise, not dropped)."""
        geo = self.get(status.spec)
        try:
            return self._view(status, geo)
        except ValueError:
            if status.spec not in self._warned:
                self._warned.add(status.spec)
                _log.warning("viewer: an exercise status with non-finite values is not drawn")
            return None

    @staticmethod
    def _view(status: ExerciseStatus, geo: _Geometry) -> ExerciseView:
        return ExerciseView(
            kind=status.spec.kind,
            mode=status.spec.mode,
            targets_m=geo.targets_m,
            paths_m=geo.paths_m,
            target_radius_m=status.spec.reach_tolerance_m,
            p_ref_m=np.array(status.p_ref_m),
            p_cue_m=None if status.p_cue_m is None else np.array(status.p_cue_m),
            elapsed_s=status.elapsed_s,
            duration_s=status.duration_s,
            k_scale=status.k_scale,
            assistance_k_scale=status.assistance_k_scale,
            mean_k_scale=status.mean_k_scale,
            assisted=status.assisted,
            trial_index=status.trial_index,
            n_trials=status.n_trials,
            trials_ended=status.trials_ended,
            trials_succeeded=status.trials_succeeded,
            finished=status.finished,
            virtual_patient=status.virtual_patient,
        )


def _view_session_state(st: RobotState, state: SessionState | None) -> ViewSessionState:
    if any(a.code is FaultCode.ESTOP for a in st.alarms):
        return ViewSessionState.ESTOPPED
    if st.alarms:
        return ViewSessionState.FAULT
    if state in (SessionState.ARMED, SessionState.RUNNING, SessionState.PAUSED):
        return ViewSessionState.ARMED
    if state in (SessionState.CALIBRATED, SessionState.STOPPED):
        return ViewSessionState.IDLE
    return ViewSessionState.NO_SESSION


_REFUSALS: tuple[type[Exception], ...] = (HTTPException, *DOMAIN_ERRORS)
"""What committing a prescription may refuse with (each says why for a person)."""


class VirtualHand:
    """The simulated patient's hand: a spring-damper from the endpoint to a dragged target.

    Every ``period_s`` (a thread; it idles while no hand is set) the hand point moves towards
    the dragged target at no more than ``HAND_SPEED_M_PER_S`` (a hand does not jump; it starts
    at the endpoint, so grabbing does not step the force), and the force on the arm
    f = k (hand − p) − b ṗ, from the latest state, clamped to ``HAND_FORCE_MAX_N`` and to 80 % of
    the session's force cap, is sent through
    :meth:`~backend.app.sessions.SessionManager.external_force` (the lease holder's path). A
    target of None lets go: the force ramps to zero over ``HAND_RELEASE_S``. The end of the
    session or the loss of the lease also lets go (the session manager zeroes the force when it
    releases the robot, and the next send is refused).
    """

    def __init__(
        self,
        sessions: SessionManager,
        robot: RobotPort,
        geometry: ArmGeometry,
        *,
        period_s: float,
        clinic_force_max_n: float,
    ) -> None:
        self._sessions = sessions
        self._robot = robot
        self._geometry = geometry
        self._period_s = period_s
        self._clinic_force_max_n = clinic_force_max_n
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._target: tuple[float, float] | None = None
        self._session_id: uuid.UUID | None = None
        self._holder = ""
        self._force_max_n = HAND_FORCE_MAX_N
        self._thread: threading.Thread | None = None
        self.updates = 0

    @property
    def target_m(self) -> tuple[float, float] | None:
        """The dragged target, metres, or None."""
        return self._target

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="viewer-hand", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._lock:
            sid, holder = self._session_id, self._holder
            self._target, self._session_id = None, None
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if sid is not None:
            self._send(sid, holder, (0.0, 0.0))

    def set(
        self,
        session_id: uuid.UUID | None,
        target_m: tuple[float, float] | None,
        holder: str,
        *,
        force_cap_n: float | None,
    ) -> None:
        """Pull towards ``target_m`` (m) for the lease ``holder`` of ``session_id``; None lets go
        (of the current session: ``session_id`` and ``holder`` are then ignored)."""
        cap = min(HAND_FORCE_MAX_N, _HAND_CAP_SHARE * self._clinic_force_max_n)
        if force_cap_n is not None:
            cap = min(cap, _HAND_CAP_SHARE * force_cap_n)
        with self._lock:
            self._target = target_m
            if target_m is not None:
                self._session_id, self._holder, self._force_max_n = session_id, holder, cap
        self._wake.set()

    def force_n(self, st: RobotState, hand_m: np.ndarray, cap_n: float) -> np.ndarray:
        """The force on the arm, N, base frame: spring to the hand, damper on ṗ, clamped."""
        q = np.array(st.q_rad)
        pd = jacobian(self._geometry, q) @ np.array(st.qd_rad_per_s)
        f = HAND_K_N_PER_M * (hand_m - np.array(st.p_m)) - HAND_B_NS_PER_M * pd
        norm = float(np.hypot(f[0], f[1]))
        if not math.isfinite(norm):
            return np.zeros(2)
        out: np.ndarray = f if norm <= cap_n else f * (cap_n / norm)
        return out

    def _send(self, session_id: uuid.UUID, holder: str, f: tuple[float, float]) -> bool:
        try:
            self._sessions.external_force(session_id, holder=holder, f_n=f)
        except (SessionConflictError, RobotUnavailableError) as exc:
            _log.info("viewer hand released: %s", exc)
            return False
        return True

    def _run(self) -> None:
        hand: np.ndarray | None = None  # where the hand is now (None: not holding)
        release = 0.0  # remaining share of the force while letting go
        while not self._stop.is_set():
            with self._lock:
                target, sid, holder, cap = (
                    self._target,
                    self._session_id,
                    self._holder,
                    self._force_max_n,
                )
            st = self._robot.latest()
            if hand is None and (target is None or sid is None or st is None):
                self._wake.wait()
                self._wake.clear()
                continue
            if st is None or sid is None:
                hand = None
                continue
            step = HAND_SPEED_M_PER_S * self._period_s
            if hand is None:
                hand = np.array(st.p_m)
            if target is not None:
                release = 1.0
                delta = np.array(target) - hand
                dist = float(np.hypot(delta[0], delta[1]))
                hand = hand + (delta if dist <= step else delta * (step / dist))
            else:
                release -= self._period_s / HAND_RELEASE_S
            f = max(0.0, release) * self.force_n(st, hand, cap)
            ok = self._send(sid, holder, (float(f[0]), float(f[1])))
            self.updates += 1
            if not ok or release <= 0.0:
                if not ok:
                    with self._lock:
                        if self._session_id == sid:
                            self._target = None
                hand = None
                continue
            self._stop.wait(self._period_s)


class ServiceViewer:
    """The 3D view of the service: proxy (always), viser server and hand (while started)."""

    def __init__(self, settings: Settings) -> None:
        self._settings = settings
        self.registry = ConnectionRegistry()
        self.service: ViewerService | None = None
        self.hand: VirtualHand | None = None
        self._ctx: AppContext | None = None
        self._cache: dict[tuple[uuid.UUID, uuid.UUID | None], _Rx | None] = {}
        self._cache_lock = threading.Lock()
        self._key: tuple[object, ...] | None = None
        self._state: ViewerState | None = None
        self._exercises = ExerciseGeometryCache()
        self.proxy = ViewerProxy(
            upstream_port=lambda: None if self.service is None else self.service.port,
            authenticate=self.principal_from_cookie,
            allowed_origins=settings.own_origins(),
            registry=self.registry,
            same_origin_frames=True,  # the dashboard's session page embeds /viewer/
            # Esc inside the view: the robot-wide e-stop (its route, as the E-STOP button's).
            page_scripts={ESC_ESTOP_SCRIPT_NAME: esc_estop_script(ROBOT_ESTOP_PATH)},
        )

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self, ctx: AppContext) -> None:
        """Start viser on loopback and the hand thread (inside the service's running loop).

        The view is not in the safety path: when it cannot start, the service runs without it
        (logged; ``/viewer/`` then answers 503 and the dashboard hides it).
        """
        try:
            self._start(ctx)
        except Exception:  # noqa: BLE001 - the view is optional: any start failure is logged
            _log.exception("the 3D view did not start; the service runs without it")
            self.service = None
            if self.hand is not None:
                self.hand.stop()
                self.hand = None

    def _start(self, ctx: AppContext) -> None:
        s = self._settings
        self._ctx = ctx
        if ctx.robot.simulated:
            self.hand = VirtualHand(
                ctx.sessions,
                ctx.robot,
                s.geometry(),
                period_s=1.0 / s.live_rate_hz,
                clinic_force_max_n=s.clinic_force_max_n,
            )
            self.hand.start()
        service = ViewerService(
            geometry=s.geometry(),
            get_state=self.get_state,
            apply_prescription=self.apply_prescription,
            estop=self.estop,
            holds_control=self.holds_control,
            set_hand_target=self.set_hand_target if ctx.robot.simulated else None,
            registry=self.registry,
            motors=s.motor_limits(),
            caps=s.clinic_caps(),
            frame_rate_hz=s.viewer_frame_rate_hz,
        )
        service.start()
        self.service = service

    async def stop(self) -> None:
        """Close the proxy's upstream client, then stop viser and the hand (this order)."""
        await self.proxy.aclose()
        service, self.service = self.service, None
        if service is not None:
            await asyncio.to_thread(service.stop)
        if self.hand is not None:
            self.hand.stop()
            self.hand = None
        self._ctx = None

    # -- authentication and control ----------------------------------------------------------
    def _principal(self, token: str | None) -> Principal | None:
        ctx = self._ctx
        if ctx is None or not token:
            return None
        from backend.app.access import may_watch_robot

        with ctx.db.reader() as s:
            p = authenticate(ctx, s, token)
            # The REST rule for the session on view (backend.app.access).
            return p if p is not None and may_watch_robot(ctx, s, p) else None

    async def principal_from_cookie(self, conn: HTTPConnection) -> Principal | None:
        """The dashboard's log-in (the ``rehab_session`` cookie), checked off the event loop."""
        return await run_in_threadpool(self._principal, conn.cookies.get(COOKIE_NAME))

    def holds_control(self, principal: object) -> bool:
        """The principal's credential holds the lease of the session holding the robot."""
        ctx = self._ctx
        return (
            ctx is not None
            and isinstance(principal, Principal)
            and may_control(principal)
            and ctx.sessions.holds_lease(principal.credential_id)
        )

    # -- state -------------------------------------------------------------------------------
    def _prescription(self, session_id: uuid.UUID, rx_id: uuid.UUID | None) -> _Rx | None:
        """The session's prescription (``rx_id``, or the session's stored one), cached."""
        key = (session_id, rx_id)
        with self._cache_lock:
            if key in self._cache:
                return self._cache[key]
        ctx = self._ctx
        if ctx is None:
            return None
        with ctx.db.reader() as s:
            row = s.get(TherapySession, session_id)
            rx = None
            if row is not None:
                rx = s.get(Prescription, rx_id if rx_id is not None else row.prescription_id)
            patient = None if row is None else s.get(Patient, row.patient_id)
            value = None if rx is None else _rx_of(rx, patient)
        with self._cache_lock:
            if len(self._cache) >= _CACHE_MAX:
                self._cache.clear()
            self._cache[key] = value
        return value

    def get_state(self) -> ViewerState | None:
        """The render thread's callback (40 Hz): :meth:`snapshot`, or the last state unchanged
        while no viewer is connected (the render thread then skips the frame)."""
        if len(self.registry) == 0 and self._state is not None:
            return self._state
        return self.snapshot()

    def snapshot(self) -> ViewerState | None:
        """The view's state now: the same object when nothing changed."""
        ctx = self._ctx
        if ctx is None:
            return None
        st = ctx.robot.latest()
        if st is None:
            return None
        ctl = ctx.sessions.control()
        if ctl is not None:
            sid: uuid.UUID | None = ctl.session_id
            rx_id, state = ctl.prescription_id, ctl.state
        else:
            sid, rx_id, state = ctx.sessions.last_holder(), None, None
        hand = None if self.hand is None else self.hand.target_m
        status = st.exercise
        key = (st.t_monotonic_s, st.cycle, sid, rx_id, state, hand, status)
        if key == self._key and self._state is not None:
            return self._state
        rx = None if sid is None else self._prescription(sid, rx_id)
        view = ViewerState(
            t_monotonic_s=st.t_monotonic_s,
            q_rad=np.array(st.q_rad),
            q0_rad=None if rx is None else rx.q0_rad,
            k_target_n_per_m=None if rx is None else rx.k_target_n_per_m,
            k_achieved_n_per_m=None if rx is None else rx.k_achieved_n_per_m,
            # The control process reports the force the arm applies; the view draws the force
            # the patient applies on the endpoint (opposite sign).
            force_n=-np.array(st.force_n),
            # The simulator has an F/T sensor; RobotState does not say so for the CAN arm.
            force_source="measured" if st.simulated else "estimated",
            method=None if rx is None else rx.method,
            d_m=None if rx is None else rx.d_m,
            session_state=_view_session_state(st, state),
            alarms=tuple(f"{a.code}: {a.message}" for a in st.alarms),
            hand_target_m=None if hand is None else np.array(hand),
            simulated=st.simulated,
            exercise=None if status is None else self._exercises.view(status),
        )
        self._key, self._state = key, view
        return view

    # -- actions (viser's thread pool) -------------------------------------------------------
    def apply_prescription(self, principal: object, request: PrescriptionRequest) -> ApplyResult:
        """Commit ``request`` through the same function as ``POST /sessions/{id}/prescription``
        (reference pose: the session's current prescription's)."""
        ctx = self._ctx
        if ctx is None or not isinstance(principal, Principal) or not self.holds_control(principal):
            return ApplyResult(False, "you do not hold control")
        ctl = ctx.sessions.control()
        if ctl is None:
            return ApplyResult(False, "no session holds the robot")
        rx = self._prescription(ctl.session_id, ctl.prescription_id)
        st = ctx.robot.latest()
        q0 = rx.q0_rad if rx is not None else (None if st is None else np.array(st.q_rad))
        if q0 is None:
            return ApplyResult(False, "no arm state yet")
        k = request.k_n_per_m()
        try:
            body = SessionPrescriptionCreate(
                q_rad=[float(q0[0]), float(q0[1])],
                kx_n_per_m=float(k[0, 0]),
                ky_n_per_m=float(k[1, 1]),
                kxy_n_per_m=float(k[0, 1]),
                displacement_m=[float(request.d_m[0]), float(request.d_m[1])],
                method=request.method,
            )
            out = change_session_prescription(ctx, principal, ctl.session_id, body)
        except _REFUSALS as exc:
            return ApplyResult(False, message_of(exc))
        except ValidationError as exc:
            return ApplyResult(False, f"invalid prescription: {exc.errors()[0]['msg']}")
        running = ctl.state is SessionState.RUNNING
        return ApplyResult(
            True,
            f"v{out.version} ({out.request['method']}) is active"
            + ("; the arm ramps to it" if running else "; rendered from the next start/resume"),
        )

    def estop(self, principal: object) -> None:
        """Software e-stop from any authenticated viewer (the robot-wide e-stop), audited."""
        ctx = self._ctx
        if ctx is None or not isinstance(principal, Principal):
            raise RuntimeError("the viewer is not running")
        ctl = ctx.sessions.control()
        stopped = ctx.sessions.estop(None, actor=principal.username, user_id=principal.user_id)
        audit.record_now(
            ctx.db,
            principal,
            action="robot.estop",
            target="3d view",
            to_value={
                "session": None if ctl is None else str(ctl.session_id),
                "session_stopped": stopped,
            },
        )

    def set_hand_target(self, principal: object, target_m: tuple[float, float] | None) -> None:
        """Simulated arm: pull the endpoint towards ``target_m`` (m), or release (None)."""
        ctx, hand = self._ctx, self.hand
        if ctx is None or hand is None:
            return
        if target_m is None:
            hand.set(None, None, "", force_cap_n=None)
            return
        ctl = ctx.sessions.control()
        if ctl is None or not isinstance(principal, Principal) or not self.holds_control(principal):
            hand.set(None, None, "", force_cap_n=None)
            return
        rx = self._prescription(ctl.session_id, ctl.prescription_id)
        hand.set(
            ctl.session_id,
            target_m,
            principal.credential_id,
            force_cap_n=None if rx is None else rx.force_max_n,
        )
