"""A simulated, moving state source for the viewer's demo, tests and benchmark (layer: backend
viewer; no control process, no hardware).

:class:`DemoArm` stands in for the service: it holds a prescription (mapped with the real
mapper), moves the endpoint on a slow loop about p0 (a patient pushing against the spring), or,
with ``exercise=True``, along a looping centre-out reaching exercise about p0 (the reference
point on the exercise's nominal trajectory, the endpoint a little behind it), or towards a
dragged hand, reports the force an ideal rendering of the achieved stiffness gives,
and implements the viewer's callbacks (apply, e-stop, hand, control). It is not the control
process: nothing here is in a safety path.
"""

from __future__ import annotations

import contextlib
import math
import secrets
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable

import numpy as np
from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import RedirectResponse, Response
from starlette.routing import Mount, Route

from backend.exercises import ExerciseKind, ExerciseMode, ExerciseSpec, exercise_geometry
from backend.stiffness import Method, map_stiffness
from backend.viewer.proxy import ViewerProxy
from backend.viewer.registry import ConnectionRegistry
from backend.viewer.server import ViewerService
from backend.viewer.state import (
    ApplyResult,
    ExerciseView,
    PrescriptionRequest,
    SessionState,
    ViewerState,
)
from hardware.arm import (
    DEFAULT_GEOMETRY,
    ArmGeometry,
    ArmModelError,
    elbow_branch,
    forward_kinematics,
    inverse_kinematics,
)


class DemoArm:
    """A thread-safe fake of the service's state and callbacks.

    Args:
        geometry: the arm.
        q0_rad: reference pose of the initial prescription (2,), radians.
        controller: the principal that holds control (others view).
        amplitude_m: radius of the endpoint's loop about p0, metres.
        period_s: period of the loop, seconds.
        exercise: run a looping reaching exercise (4 targets 6 cm about p0) instead of the loop.
    """

    def __init__(
        self,
        geometry: ArmGeometry = DEFAULT_GEOMETRY,
        *,
        q0_rad: tuple[float, float] = (math.radians(30.0), math.radians(30.0)),
        controller: object = "therapist",
        amplitude_m: float = 0.02,
        period_s: float = 6.0,
        exercise: bool = False,
    ) -> None:
        self.geometry = geometry
        self.controller = controller
        self.amplitude_m = amplitude_m
        self.period_s = period_s
        self._lock = threading.Lock()
        self._q0 = np.asarray(q0_rad, dtype=np.float64)
        self._t0 = time.monotonic()
        self._hand: np.ndarray | None = None
        self._session = SessionState.ARMED
        self.applied: list[tuple[object, PrescriptionRequest]] = []
        self.estops: list[object] = []
        self.hands: list[tuple[object, tuple[float, float] | None]] = []
        self._k = np.diag([1500.0, 800.0])
        self._method = Method.SECANT
        self._d = np.array([0.03, 0.0])
        self._k_ach = self._map(self._k, self._d, self._method)
        self.exercise_spec: ExerciseSpec | None = None
        if exercise:
            p0 = forward_kinematics(geometry, self._q0)
            self.exercise_spec = ExerciseSpec(
                kind=ExerciseKind.REACH,
                mode=ExerciseMode.ASSIST_AS_NEEDED,
                centre_m=(float(p0[0]), float(p0[1])),
                n_targets=4,
                distance_m=0.06,
                lead_in_s=0.5,
            )
            self._exercise = self.exercise_spec.build(lambda x, y: True)
            geo = exercise_geometry(self._exercise)
            self.exercise_targets_m = np.array(geo["targets_m"], dtype=np.float64)
            paths = geo["paths_m"]
            self.exercise_paths_m = tuple(
                np.array(p, dtype=np.float64) for p in (paths if isinstance(paths, list) else [])
            )

    def _map(self, k: np.ndarray, d: np.ndarray, method: Method) -> np.ndarray:
        result = map_stiffness(self.geometry, self._q0, k, d, method)
        if not result.feasible:
            raise ValueError("; ".join(v.message for v in result.violations))
        return np.asarray(result.k_achieved_n_per_m)

    # -- viewer callbacks --------------------------------------------------------------------
    def holds_control(self, principal: object) -> bool:
        """Only ``controller`` holds control."""
        return principal == self.controller

    def apply_prescription(self, principal: object, request: PrescriptionRequest) -> ApplyResult:
        """Map and adopt ``request`` (refused without control, when infeasible, or e-stopped)."""
        if not self.holds_control(principal):
            return ApplyResult(False, "you do not hold control")
        with self._lock:
            if self._session is SessionState.ESTOPPED:
                return ApplyResult(False, "e-stop latched (demo: restart to recover)")
        k = request.k_n_per_m()
        d = np.asarray(request.d_m)
        try:
            k_ach = self._map(k, d, request.method)
        except (ValueError, ArmModelError) as exc:
            return ApplyResult(False, str(exc))
        with self._lock:
            self._k, self._d, self._method, self._k_ach = k, d, request.method, k_ach
            self.applied.append((principal, request))
        return ApplyResult(True, f"{request.method.value} prescription active")

    def estop(self, principal: object) -> None:
        """Latch the e-stop."""
        with self._lock:
            self._session = SessionState.ESTOPPED
            self.estops.append(principal)

    def set_hand_target(self, principal: object, p_m: tuple[float, float] | None) -> None:
        """Pull the endpoint towards ``p_m`` (metres), or release it."""
        with self._lock:
            self._hand = None if p_m is None else np.asarray(p_m, dtype=np.float64)
            self.hands.append((principal, p_m))

    # -- state -------------------------------------------------------------------------------
    def state(self, now_s: float | None = None) -> ViewerState:
        """The state at ``now_s`` (monotonic seconds; default now)."""
        t = time.monotonic() if now_s is None else now_s
        with self._lock:
            q0, k_ach, hand = self._q0, self._k_ach, self._hand
            session, k, d, method = self._session, self._k, self._d, self._method
        p0 = forward_kinematics(self.geometry, q0)
        exercise = None
        if self.exercise_spec is not None and session is not SessionState.ESTOPPED:
            exercise = self._exercise_view(t)
        if session is SessionState.ESTOPPED:
            p = p0
        elif hand is not None:
            p = hand
        elif exercise is not None:
            p = exercise.p_ref_m + np.array([-0.004, -0.003])
        else:
            w = 2.0 * math.pi * (t - self._t0) / self.period_s
            p = p0 + self.amplitude_m * np.array([math.cos(w), 0.6 * math.sin(2.0 * w)])
        try:
            q = inverse_kinematics(self.geometry, p, branch=int(elbow_branch(q0)), q_near_rad=q0)
        except ArmModelError:
            q, p = q0, p0
        force = k_ach @ (forward_kinematics(self.geometry, q) - p0)
        return ViewerState(
            t_monotonic_s=t,
            q_rad=q,
            q0_rad=q0,
            k_target_n_per_m=k,
            k_achieved_n_per_m=k_ach,
            force_n=force,
            force_source="estimated",
            method=method,
            d_m=d,
            session_state=session,
            alarms=("software e-stop pressed",) if session is SessionState.ESTOPPED else (),
            hand_target_m=hand,
            simulated=True,
            exercise=exercise,
        )

    def _exercise_view(self, t: float) -> ExerciseView:
        """The looping demo exercise at monotonic time ``t`` (the nominal trajectory)."""
        spec, ex = self.exercise_spec, self._exercise
        if spec is None:  # only called with an exercise
            raise RuntimeError("the demo has no exercise to show")
        tau = (t - self._t0) % ex.t_total_s
        k = ex.leg_index(tau)
        leg = ex.legs[k]
        ref = ex.nominal_m(tau)
        started = tau >= leg.t_start_s
        return ExerciseView(
            kind=spec.kind,
            mode=spec.mode,
            targets_m=self.exercise_targets_m,
            paths_m=self.exercise_paths_m,
            target_radius_m=spec.reach_tolerance_m,
            p_ref_m=np.array(spec.centre_m if ref is None else ref),
            p_cue_m=np.array(leg.path.end_m) if started else None,
            elapsed_s=tau,
            duration_s=ex.t_total_s,
            k_scale=0.8,
            assistance_k_scale=0.8,
            mean_k_scale=0.9,
            assisted=k % 2 == 0,
            trial_index=k if started else None,
            n_trials=len(ex.legs),
            trials_ended=k,
            trials_succeeded=max(0, k - 1),
            finished=False,
            virtual_patient=True,
        )


DEMO_COOKIE = "rehab_viewer_demo"


def create_demo_app(
    demo: DemoArm,
    *,
    allowed_origins: tuple[str, ...],
    frame_rate_hz: float = 40.0,
    mount_path: str = "/viewer",
) -> tuple[Starlette, ViewerService, ViewerProxy]:
    """A small Starlette app wiring the viewer the way the service does (demo and tests).

    ``GET /login`` and ``GET /login-viewer`` set a session cookie for the controlling therapist
    or for a view-only viewer (loopback demo only: there is no password), then redirect to the
    view under ``mount_path``.
    """
    sessions = {secrets.token_urlsafe(24): demo.controller, secrets.token_urlsafe(24): "viewer"}
    by_principal = {p: s for s, p in sessions.items()}

    def authenticate(conn: HTTPConnection) -> object | None:
        return sessions.get(conn.cookies.get(DEMO_COOKIE, ""))

    registry = ConnectionRegistry()
    service = ViewerService(
        geometry=demo.geometry,
        get_state=demo.state,
        apply_prescription=demo.apply_prescription,
        estop=demo.estop,
        holds_control=demo.holds_control,
        set_hand_target=demo.set_hand_target,
        registry=registry,
        frame_rate_hz=frame_rate_hz,
    )
    proxy = ViewerProxy(
        upstream_port=lambda: service.port,
        authenticate=authenticate,
        allowed_origins=allowed_origins,
        registry=registry,
    )

    def login_as(principal: object) -> Callable[[Request], Awaitable[Response]]:
        async def login(request: Request) -> Response:
            response = RedirectResponse(mount_path + "/", 303)
            response.set_cookie(
                DEMO_COOKIE, by_principal[principal], httponly=True, samesite="strict"
            )
            return response

        return login

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        service.start()
        try:
            yield
        finally:
            await proxy.aclose()  # first: its keep-alive connection would hold viser's stop
            service.stop()

    app = Starlette(
        routes=[
            Route("/login", login_as(demo.controller)),
            Route("/login-viewer", login_as("viewer")),
            Mount(mount_path, app=proxy),
        ],
        lifespan=lifespan,
    )
    app.state.sessions = by_principal
    return app, service, proxy
