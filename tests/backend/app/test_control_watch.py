"""The supervision's values: the restart back-off, how a process ended in words, the link's
reason (``backend.app.control_watch``; the real kill -9 is ``test_supervision.py``)."""

from __future__ import annotations

import pytest

from backend.app.control_watch import LinkState, RestartBackoff, RobotLink, exit_words


def test_the_back_off_doubles_up_to_its_cap_and_resets_after_a_stable_run() -> None:
    b = RestartBackoff(first_delay_s=1.0, max_delay_s=30.0, stable_s=60.0)
    assert [b.failed(ran_s=2.0) for _ in range(7)] == [1.0, 2.0, 4.0, 8.0, 16.0, 30.0, 30.0]
    assert b.failures == 7
    assert b.failed(ran_s=60.0) == 1.0  # it ran stably: a first failure again
    assert b.failures == 1
    assert b.failed(ran_s=0.0) == 2.0


@pytest.mark.parametrize(
    ("first", "cap", "stable"), [(0.0, 1.0, 1.0), (2.0, 1.0, 1.0), (1.0, 2.0, 0.0)]
)
def test_a_back_off_that_makes_no_sense_is_refused(first: float, cap: float, stable: float) -> None:
    with pytest.raises(ValueError, match="back-off needs"):
        RestartBackoff(first_delay_s=first, max_delay_s=cap, stable_s=stable)


@pytest.mark.parametrize(
    ("code", "words"),
    [
        (-9, "stopped unexpectedly (killed by signal 9, SIGKILL)"),
        (-11, "stopped unexpectedly (killed by signal 11, SIGSEGV)"),
        (1, "stopped unexpectedly (it exited with code 1)"),
        (0, "stopped unexpectedly (it exited by itself)"),
        (None, "stopped unexpectedly"),
    ],
)
def test_how_a_process_ended_in_words(code: int | None, words: str) -> None:
    assert exit_words(code) == words


def test_the_links_reason_says_what_happens_next() -> None:
    cause = exit_words(-9)
    backoff = RobotLink(LinkState.BACKOFF, failures=3, cause=cause, restart_at_s=104.0)
    assert backoff.degraded
    assert not backoff.up
    assert backoff.restart_in_s(100.0) == 4.0
    assert backoff.reason(100.0) == (
        "the control process stopped unexpectedly (killed by signal 9, SIGKILL); "
        "restarting in 4 s after 3 failures"
    )
    starting = RobotLink(LinkState.RESTARTING, failures=1, cause=cause)
    assert starting.degraded
    assert starting.reason(0.0).endswith("a new one is starting (after 1 failure)")
    ok = RobotLink(LinkState.OK, failures=1, restarts=1, cause=cause)
    assert ok.up
    assert not ok.degraded
    assert ok.reason(0.0).startswith("the control process runs (restarted 1 time;")
    assert not RobotLink(LinkState.DISABLED).degraded
    assert RobotLink(LinkState.STOPPED).degraded
