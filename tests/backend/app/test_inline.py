"""Short request work on the event loop: :func:`backend.app.inline.run_inline` runs one call
per loop iteration (the loop's other tasks run between any two), and :func:`short_read` routes
run there on SQLite and in the thread pool on PostgreSQL, with their connection returned before
the answer."""

from __future__ import annotations

import asyncio
import itertools
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.deps import short_read
from backend.app.inline import run_inline
from tests.backend.app.conftest import add_user, new_patient


def test_other_tasks_run_between_any_two_queued_calls() -> None:
    order: list[str] = []

    def work(i: int) -> int:
        order.append(f"call {i}")
        return i * i

    async def ticker(stop: asyncio.Event) -> None:
        while not stop.is_set():
            order.append("tick")
            await asyncio.sleep(0)

    async def main() -> list[int]:
        stop = asyncio.Event()
        t = asyncio.create_task(ticker(stop))
        await asyncio.sleep(0)
        results = await asyncio.gather(*(run_inline(work, i) for i in range(6)))
        stop.set()
        await t
        return list(results)

    assert asyncio.run(main()) == [0, 1, 4, 9, 16, 25]
    calls = [i for i, o in enumerate(order) if o.startswith("call")]
    assert [order[i] for i in calls] == [f"call {i}" for i in range(6)]  # in the order queued
    assert all(b - a > 1 for a, b in itertools.pairwise(calls)), order


def test_an_error_reaches_its_caller_and_the_next_call_still_runs() -> None:
    def boom() -> None:
        raise ValueError("bad input")

    async def main() -> int:
        with pytest.raises(ValueError, match="bad input"):
            await run_inline(boom)
        return await run_inline(lambda: 7)

    assert asyncio.run(main()) == 7


def test_a_call_whose_caller_was_cancelled_while_it_waited_does_not_run() -> None:
    ran: list[int] = []

    async def main() -> None:
        first = asyncio.create_task(run_inline(ran.append, 1))
        second = asyncio.create_task(run_inline(ran.append, 2))
        await asyncio.sleep(0)  # both queued
        second.cancel()
        await first
        with pytest.raises(asyncio.CancelledError):
            await second
        await run_inline(ran.append, 3)

    asyncio.run(main())
    assert ran == [1, 3]


@short_read
def _reader_thread(db: Session) -> int:
    assert db.execute(text("SELECT 1")).scalar() == 1
    return threading.get_ident()


def test_a_short_read_runs_on_the_loop_with_sqlite_and_in_the_pool_with_postgresql(
    database_url: str,
) -> None:
    database = Database(database_url)
    try:

        async def main() -> tuple[int, int, int]:
            with database.reader() as s:
                ident = await _reader_thread(db=s)
                return ident, threading.get_ident(), database.engine.pool.checkedout()  # type: ignore[attr-defined]

        ran_on, loop_thread, checked_out = asyncio.run(main())
    finally:
        database.dispose()
    if database.is_sqlite:
        assert ran_on == loop_thread
        assert checked_out == 0  # the connection went back before the route answered
    else:
        assert ran_on != loop_thread  # network I/O: in the thread pool


def test_a_short_read_route_must_take_its_session_by_name() -> None:
    @short_read
    def no_db(x: int) -> int:
        return x

    with pytest.raises(TypeError, match="db: ReadDb"):
        asyncio.run(no_db(1))


def test_many_concurrent_short_reads_share_the_pool_without_exhausting_it(
    client: TestClient,
) -> None:
    """More concurrent requests than the pool has connections (40 + 10 overflow): each holds
    its connection only while its body runs, so none waits for one."""
    h = add_user(client, "t.inline", "therapist")
    pid = new_patient(client, h)

    def get(_: int) -> int:
        return client.get(f"/api/patients/{pid}", headers=h).status_code

    with ThreadPoolExecutor(80) as pool:
        codes = list(pool.map(get, range(160)))
    assert codes == [200] * 160
    assert client.app.state.ctx.db.engine.pool.checkedout() == 0  # type: ignore[attr-defined]


def test_no_worker_task_is_left_when_the_queue_is_empty() -> None:
    async def main() -> tuple[int, int]:
        assert await run_inline(lambda: 1) == 1
        await asyncio.sleep(0)  # the worker's last step
        left = len(asyncio.all_tasks()) - 1  # this one
        again = await run_inline(lambda: 2)  # a new worker starts
        return left, again

    assert asyncio.run(main()) == (0, 2)
