"""The live 3D view wired into the real service (uvicorn, the simulated control process spawned
as in production), through its authenticating proxy with the wire-level fake browser: the login,
the scene state against the robot and the stored prescription, Apply through the prescription
route's logic, the e-stop from a view-only viewer, and the simulated patient's hand."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn

from backend.app.context import AppContext
from backend.app.deps import authenticate
from backend.app.main import create_app
from backend.app.robot import RobotState
from backend.app.settings import RobotMode
from backend.app.viewer import ServiceViewer
from backend.stiffness import Method
from backend.viewer import PrescriptionRequest, ViewerService
from backend.viewer.scene import build_scene, ellipse_drawing
from hardware.arm import forward_kinematics
from tests.backend.app.conftest import ADMIN_PASSWORD, PASSWORD, PRESCRIPTION, make_settings
from tests.backend.viewer.wire import FakeViewer, Message

pytestmark = pytest.mark.timeout(120)

_WAIT_S = 60.0  # generous: a loaded 2-core machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Login:
    """One log-in: its bearer header and the dashboard's cookie (the same credential)."""

    headers: dict[str, str]
    cookie: str


@dataclass
class Served:
    port: int
    ctx: AppContext
    http: httpx.Client
    therapist: Login
    therapist_view: Login  # a second log-in of the same therapist: not the lease holder
    researcher: Login
    admin: Login

    @property
    def origin(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def viewer(self) -> ServiceViewer:
        assert isinstance(self.ctx.viewer, ServiceViewer)
        return self.ctx.viewer

    @property
    def view(self) -> ViewerService:
        assert self.viewer.service is not None
        return self.viewer.service

    def robot(self) -> RobotState:
        st = self.ctx.robot.latest()
        assert st is not None
        return st

    def fake(self, who: Login) -> FakeViewer:
        return FakeViewer(
            f"ws://127.0.0.1:{self.port}/viewer/view", cookie=who.cookie, origin=self.origin
        )


def _login(http: httpx.Client, username: str, password: str = PASSWORD) -> Login:
    r = http.post("/api/auth/token", data={"username": username, "password": password})
    assert r.status_code == 200, r.text
    token = r.json()["access_token"]
    http.cookies.clear()
    return Login({"Authorization": f"Bearer {token}"}, f"rehab_session={token}")


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    tmp: Path = tmp_path_factory.mktemp("viewer-service")
    port = _free_port()
    settings = make_settings(
        tmp,
        robot=RobotMode.SIM,
        port=port,
        lease_timeout_s=30.0,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
    )
    app = create_app(settings)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the service did not start")
        time.sleep(0.05)
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", trust_env=False, timeout=30.0)
    try:
        admin = _login(http, "admin", ADMIN_PASSWORD)
        for name, role in (("ther_view", "therapist"), ("res_view", "researcher")):
            r = http.post(
                "/api/users",
                json={"username": name, "password": PASSWORD, "role": role},
                headers=admin.headers,
            )
            assert r.status_code == 201, r.text
        yield Served(
            port=port,
            ctx=app.state.ctx,
            http=http,
            therapist=_login(http, "ther_view"),
            therapist_view=_login(http, "ther_view"),
            researcher=_login(http, "res_view"),
            admin=admin,
        )
    finally:
        http.close()
        server.should_exit = True
        thread.join(timeout=30.0)


def _running_session(s: Served) -> tuple[str, str, dict[str, Any]]:
    """(patient id, session id, prescription) of a new session, armed and running."""
    h = s.therapist.headers
    r = s.http.post("/api/patients", json={"affected_side": "left"}, headers=h)
    pid = r.json()["id"]
    rx = s.http.post(f"/api/patients/{pid}/prescriptions", json=PRESCRIPTION, headers=h).json()
    r = s.http.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    sid = r.json()["id"]
    for action in ("calibrate", "recover", "arm", "start"):
        for _attempt in range(3):
            r = s.http.post(f"/api/sessions/{sid}/{action}", headers=h)
            if r.status_code == 200 or "no fresh reading" not in r.text:
                break
            time.sleep(0.5)  # the simulated motors missed a reply (a loaded machine)
        assert r.status_code == 200, (action, r.text)
    assert r.json()["state"] == "running"

    def ramped() -> bool:  # the switch into the stiffness mode ramps from a limp arm
        st = s.ctx.robot.latest()
        return st is not None and st.mode == "stiffness_hybrid" and st.ramp_progress >= 1.0

    _until(ramped, "the stiffness ramp")
    return pid, sid, rx


def _until(ok: Callable[[], bool], what: str, timeout_s: float = _WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not ok():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


async def _auntil(ok: Callable[[], bool], what: str, timeout_s: float = _WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not ok():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


def _with_viewer(s: Served, who: Login, body: Callable[[FakeViewer], Awaitable[None]]) -> None:
    async def go() -> None:
        async with s.fake(who) as fake:
            await fake.send_camera()
            await body(fake)

    asyncio.run(go())


def test_view_needs_the_dashboard_login(served: Served) -> None:
    http = served.http
    http.cookies.clear()
    assert http.get("/viewer/").status_code == 401
    assert http.get("/viewer/view").status_code == 401
    # A bearer token is not the dashboard's log-in; the cookie is.
    assert http.get("/viewer/", headers=served.therapist.headers).status_code == 401
    cookie = {"Cookie": served.researcher.cookie}
    r = http.get("/viewer/", headers=cookie)
    assert r.status_code == 307
    assert r.headers["location"] == "view"
    r = http.get("/viewer/view", headers=cookie)  # (httpx drops a Cookie header on redirects)
    assert r.status_code == 200
    assert b"<html" in r.content[:2000].lower()
    # The dashboard (same origin) may embed it; nobody else may.
    assert r.headers["x-frame-options"] == "SAMEORIGIN"

    async def refused() -> tuple[int | None, str]:
        async with FakeViewer(
            f"ws://127.0.0.1:{served.port}/viewer/view", origin=served.origin
        ) as fake:
            return await fake.closed()

    assert asyncio.run(refused()) == (1008, "not authenticated")


def test_scene_follows_the_robot_and_the_active_prescription(served: Served) -> None:
    s = served
    _pid, _sid, rx = _running_session(s)
    viewer = s.viewer
    geometry = s.ctx.settings.geometry()
    _until(
        lambda: (st := viewer.snapshot()) is not None and st.k_target_n_per_m is not None,
        "the session's state",
    )
    state = viewer.snapshot()
    assert state is not None
    assert state.k_target_n_per_m is not None
    assert state.k_achieved_n_per_m is not None
    assert state.q0_rad is not None
    # The state is the robot's, the ellipses the stored mapper numbers.
    assert np.allclose(state.q_rad, s.robot().q_rad, atol=2e-3)
    stored = s.http.get(f"/api/prescriptions/{rx['id']}", headers=s.therapist.headers).json()
    assert np.allclose(state.k_target_n_per_m, stored["result"]["target_k_n_per_m"])
    assert np.allclose(state.k_achieved_n_per_m, stored["result"]["achieved_k_n_per_m"])
    assert np.allclose(state.q0_rad, PRESCRIPTION["q_rad"])
    assert state.method == "hybrid"
    assert state.session_state == "armed"
    assert state.simulated
    scene = build_scene(geometry, state)
    p0 = forward_kinematics(geometry, np.array(PRESCRIPTION["q_rad"]))
    want = ellipse_drawing(np.array(stored["result"]["target_k_n_per_m"]), p0)
    assert scene.requested is not None
    assert np.allclose(scene.requested.curve_m, want.curve_m)
    assert np.allclose(scene.arm.endpoint_m, forward_kinematics(geometry, state.q_rad))

    async def check(fake: FakeViewer) -> None:
        # What a browser receives: the endpoint at FK of the live q (the arm holds still).
        def endpoint(m: Message) -> bool:
            return m.get("type") == "SetPositionMessage" and m.get("name") == "/arm/endpoint"

        await fake.wait_for(endpoint, _WAIT_S)
        await asyncio.sleep(0.5)
        last = [m for m in fake.messages if endpoint(m)][-1]["position"]
        now = s.ctx.robot.latest()
        assert now is not None
        p = forward_kinematics(geometry, np.array(now.q_rad))
        assert np.allclose(last[:2], p, atol=1e-3), (last, p)

    _with_viewer(s, s.researcher, check)
    assert s.http.post(f"/api/sessions/{_sid}/end", headers=s.therapist.headers).status_code == 200


def _gui_click(fake: FakeViewer, label: str) -> Awaitable[None]:
    async def go() -> None:
        await fake.set_value(await fake.gui_uuid(label, _WAIT_S), True)

    return go()


def test_apply_from_the_lease_holder_commits_a_version_and_the_arm_ramps(served: Served) -> None:
    s = served
    pid, sid, rx = _running_session(s)
    h = s.therapist.headers

    def versions() -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = s.http.get(
            f"/api/patients/{pid}/prescriptions", headers=h
        ).json()
        return out

    answers: list[str] = []

    def answer(m: Message) -> bool:
        updates = m.get("updates") if m.get("type") == "GuiUpdateMessage" else None
        text = updates.get("_markdown") if isinstance(updates, dict) else None
        return isinstance(text, str) and "pplied" in text

    async def apply_as(fake: FakeViewer, k_x: float) -> None:
        await _auntil(lambda: s.view.latest_state() is not None, "state")
        await fake.set_value(await fake.gui_uuid("k_x (N/m)", _WAIT_S), k_x)
        await asyncio.sleep(0.5)
        start = len(fake.messages)
        await _gui_click(fake, "Apply")
        m = await fake.wait_for(answer, _WAIT_S, start=start)
        answers.append(m["updates"]["_markdown"])

    # Another log-in of the same therapist, and a researcher, only view: refused.
    _with_viewer(s, s.therapist_view, lambda f: apply_as(f, 1500.0))
    _with_viewer(s, s.researcher, lambda f: apply_as(f, 1500.0))
    assert len(versions()) == 1
    assert all("you do not hold control" in a for a in answers), answers
    r = s.http.post(
        f"/api/sessions/{sid}/prescription",
        json={k: v for k, v in PRESCRIPTION.items() if k != "activate"},
        headers=s.therapist_view.headers,
    )
    assert r.status_code == 409
    assert "lease" in r.json()["detail"]
    # An infeasible one is a 409 with the violations, and nothing is written.
    r = s.http.post(
        f"/api/sessions/{sid}/prescription",
        json={**{k: v for k, v in PRESCRIPTION.items() if k != "activate"}, "kx_n_per_m": 9e5},
        headers=h,
    )
    assert r.status_code == 409, r.text
    assert r.json()["detail"]["violations"], r.text
    assert len(versions()) == 1
    kp_before = s.robot().kp_nm_per_rad

    # The holder applies k_x = 1500 N/m from the view.
    _with_viewer(s, s.therapist, lambda f: apply_as(f, 1500.0))
    assert "Applied." in answers[-1], answers[-1]
    assert "Not applied" not in answers[-1], answers[-1]
    assert len(versions()) == 2
    v1, v2 = versions()
    assert (v1["status"], v2["status"]) == ("retired", "active")
    assert v2["result"]["target_k_n_per_m"][0][0] == pytest.approx(1500.0)
    assert v2["request"]["q_rad"] == rx["request"]["q_rad"]  # same reference pose
    session = s.http.get(f"/api/sessions/{sid}", headers=h).json()
    assert session["prescription_id"] == v2["id"]
    assert session["state"] == "running"
    audit = s.http.get("/api/audit", headers=s.admin.headers).json()
    mine = [a for a in audit if a["target"] == f"prescription {v2['id']}"]
    assert {a["action"] for a in mine} == {"prescription.create", "prescription.activate"}
    assert all(a["actor"] == "ther_view" for a in mine)
    # The control process got it and ramped to the new joint gains.
    kp_new = v2["result"]["k_theta_nm_per_rad"]

    def ramped() -> bool:
        st = s.ctx.robot.latest()
        return (
            st is not None
            and st.ramp_progress >= 1.0
            and np.allclose(st.kp_nm_per_rad, kp_new, rtol=0.02)
        )

    _until(ramped, "the control process to ramp to the new Kp")
    assert not np.allclose(kp_before, kp_new, rtol=0.02)
    # ... and the view draws the new version.
    _until(
        lambda: (
            (st := s.viewer.snapshot()) is not None
            and st.k_target_n_per_m is not None
            and abs(st.k_target_n_per_m[0, 0] - 1500.0) < 1e-6
        ),
        "the view to draw the new version",
    )
    events = s.http.get(f"/api/sessions/{sid}/events", headers=h).json()
    assert any(e["kind"] == "prescription" and "v1 → v2" in e["message"] for e in events)
    assert s.http.post(f"/api/sessions/{sid}/end", headers=h).status_code == 200


def test_apply_refused_by_the_service_shows_the_rest_answers_words(served: Served) -> None:
    s = served
    pid, sid, rx = _running_session(s)
    h = s.therapist.headers
    token = s.therapist.cookie.split("=", 1)[1]
    with s.ctx.db.reader() as db:
        principal = authenticate(s.ctx, db, token)
    assert principal is not None
    assert s.viewer.holds_control(principal)
    request = PrescriptionRequest(
        k1_n_per_m=9e5,
        k2_n_per_m=9e5,
        angle_rad=0.0,
        method=Method(rx["request"]["method"]),
        d_m=(rx["request"]["displacement_m"][0], rx["request"]["displacement_m"][1]),
    )
    out = s.viewer.apply_prescription(principal, request)
    assert not out.ok
    assert out.message.startswith("the prescription is infeasible under the patient's caps")
    assert any(v["message"] in out.message for v in _infeasible_violations(s, sid)), out.message
    versions = s.http.get(f"/api/patients/{pid}/prescriptions", headers=h).json()
    assert len(versions) == 1
    assert s.http.post(f"/api/sessions/{sid}/end", headers=h).status_code == 200
    out = s.viewer.apply_prescription(principal, request)
    assert (out.ok, out.message) == (False, "you do not hold control")


def _infeasible_violations(s: Served, sid: str) -> list[dict[str, Any]]:
    """The violations the REST route answers for the same infeasible request."""
    r = s.http.post(
        f"/api/sessions/{sid}/prescription",
        json={
            **{k: v for k, v in PRESCRIPTION.items() if k != "activate"},
            "kx_n_per_m": 9e5,
            "ky_n_per_m": 9e5,
        },
        headers=s.therapist.headers,
    )
    assert r.status_code == 409, r.text
    out: list[dict[str, Any]] = r.json()["detail"]["violations"]
    return out


def test_the_hand_target_moves_the_simulated_endpoint(served: Served) -> None:
    s = served
    _pid, sid, _rx = _running_session(s)
    geometry = s.ctx.settings.geometry()
    p0 = forward_kinematics(geometry, np.array(PRESCRIPTION["q_rad"]))
    _until(
        lambda: np.hypot(*(np.array(s.robot().p_m) - p0)) < 2e-3,
        "the arm to settle at p0",
    )
    target = (float(p0[0]) + 0.05, float(p0[1]))

    async def drag(fake: FakeViewer) -> None:
        gizmo = await fake.wait_for(lambda m: m.get("type") == "TransformControlsMessage", _WAIT_S)
        owner = gizmo.get("owner", "")
        await fake.send(
            {
                "type": "TransformControlsUpdateMessage",
                "name": gizmo["name"],
                "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (*target, 0.0),
                "owner": owner,
            }
        )
        hand = s.viewer.hand
        await _auntil(lambda: hand is not None and hand.target_m is not None, "the hand")
        # Pulled towards the target: spring 400 N/m against the 800 N/m prescription.
        await _auntil(
            lambda: s.robot().p_m[0] - p0[0] > 0.008,
            "the endpoint to follow the hand",
        )
        st = s.viewer.snapshot()
        assert st is not None
        assert st.hand_target_m is not None
        assert np.allclose(st.hand_target_m, target, atol=1e-6)
        await fake.send(
            {"type": "TransformControlsDragEndMessage", "name": gizmo["name"], "owner": owner}
        )
        await _auntil(lambda: hand is not None and hand.target_m is None, "the hand to let go")
        await _auntil(
            lambda: abs(s.robot().p_m[0] - p0[0]) < 0.004,
            "the endpoint to spring back",
        )

    _with_viewer(s, s.therapist, drag)
    assert s.http.post(f"/api/sessions/{sid}/end", headers=s.therapist.headers).status_code == 200


def test_estop_from_a_view_only_viewer_reaches_the_safe_state(served: Served) -> None:
    s = served
    _pid, sid, _rx = _running_session(s)

    async def stop(fake: FakeViewer) -> None:
        await _gui_click(fake, "E-STOP — stop the arm")
        await _auntil(lambda: not s.robot().armed, "the safe state")

    _with_viewer(s, s.researcher, stop)
    st = s.ctx.robot.latest()
    assert st is not None
    assert not st.armed
    assert any(a.code == "estop" for a in st.alarms)
    _until(
        lambda: (
            s.http.get(f"/api/sessions/{sid}", headers=s.therapist.headers).json()["state"]
            == "stopped"
        ),
        "the session to be stopped",
    )

    def audited() -> bool:
        audit = s.http.get("/api/audit?action=robot.estop", headers=s.admin.headers).json()
        return any(a["actor"] == "res_view" for a in audit)

    _until(audited, "the e-stop's audit entry (written after the stop)")
    view = s.viewer.snapshot()
    assert view is not None
    assert view.session_state == "estopped"
