"""Fixtures: the demo wiring of the viewer served by uvicorn on a free loopback port."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import uvicorn

from backend.viewer import ViewerProxy, ViewerService
from backend.viewer.demo import DEMO_COOKIE, DemoArm, create_demo_app


@dataclass
class Running:
    """A served demo app."""

    port: int
    demo: DemoArm
    service: ViewerService
    proxy: ViewerProxy
    therapist_cookie: str
    viewer_cookie: str

    @property
    def origin(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/viewer/view"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def running() -> Iterator[Running]:
    yield from _serve(DemoArm())


@pytest.fixture
def running_exercise() -> Iterator[Running]:
    """The demo with a looping reaching exercise about p0."""
    yield from _serve(DemoArm(exercise=True))


def _serve(demo: DemoArm) -> Iterator[Running]:
    port = _free_port()
    app, service, proxy = create_demo_app(demo, allowed_origins=(f"http://127.0.0.1:{port}",))
    sessions = app.state.sessions
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield Running(
            port=port,
            demo=demo,
            service=service,
            proxy=proxy,
            therapist_cookie=f"{DEMO_COOKIE}={sessions[demo.controller]}",
            viewer_cookie=f"{DEMO_COOKIE}={sessions['viewer']}",
        )
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)
