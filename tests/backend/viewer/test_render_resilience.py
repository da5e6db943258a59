"""A frame that fails to draw is logged and counted; the render thread goes on drawing (a dead
render thread would leave a frozen picture on the therapist's screen)."""

from __future__ import annotations

import time

import pytest

from tests.backend.viewer.conftest import Running


def test_a_failing_frame_does_not_stop_the_render_thread(
    running: Running, monkeypatch: pytest.MonkeyPatch
) -> None:
    service = running.service
    real_draw = service._draw
    calls = {"n": 0}

    def flaky(state: object) -> None:
        calls["n"] += 1
        if calls["n"] <= 3:
            raise RuntimeError("deque mutated during iteration")
        real_draw(state)  # type: ignore[arg-type]

    monkeypatch.setattr(service, "_draw", flaky)
    deadline = time.monotonic() + 20
    while calls["n"] < 10 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert service.stats.failed_frames >= 3
    assert calls["n"] >= 10, "the render thread stopped after the failing frames"
