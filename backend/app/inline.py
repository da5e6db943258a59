"""Short synchronous request work run on the event loop, one piece per loop iteration (layer:
backend app).

On the 2-vCPU target a hop to the thread pool and back costs more than a short read or a
single mapping (``benchmarks/service.py``: GET /patients with 20 closed-loop clients, 283 ->
600 requests/s). Run directly in each request's task, though, the work of every request that
arrived together runs in one loop iteration: with 20 clients that was ~30 ms in which no timer
fired, and the 50 Hz live stream fell to 25-30 Hz and the e-stop route waited behind it.

:func:`run_inline` queues the call for one worker task per event loop, which runs one call and
then yields, so the loop's timers (the live producer, lease checks) and other tasks (the
e-stop route, the WebSocket senders) run between any two pieces of work: the loop's latency
stays that of one call, however many requests wait. The work is the same CPU as before; only
its order changes. A caller that is cancelled (its client went away) before its call started
is skipped.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

__all__ = ["run_inline"]

_P = ParamSpec("_P")
_R = TypeVar("_R")

_Job = tuple["asyncio.Future[Any]", Callable[[], Any]]


class _LoopWorker:
    """The queue and worker task of one event loop, while there is work: the task ends when
    the queue is empty (no task is left pending when the loop stops) and the next call starts
    a new one."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.queue: deque[_Job] = deque()
        self.task = loop.create_task(self._work(loop), name="inline-work")

    async def _work(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            while self.queue:
                fut, call = self.queue.popleft()
                if fut.done():  # its caller was cancelled while it waited
                    continue
                try:
                    result = call()
                except BaseException as exc:  # noqa: BLE001 - handed to the caller, who re-raises it
                    fut.set_exception(exc)
                else:
                    fut.set_result(result)
                await asyncio.sleep(0)  # let timers and other tasks run before the next call
        finally:
            # No await between the empty queue and here: a call queued from now on finds no
            # worker and starts one.
            if _workers.get(loop) is self:
                del _workers[loop]
            for fut, _call in self.queue:  # only when cancelled (the loop is stopping)
                fut.cancel()


_workers: dict[asyncio.AbstractEventLoop, _LoopWorker] = {}
"""The running worker of each event loop that has work queued (removed when it ends)."""


async def run_inline(fn: Callable[_P, _R], *args: _P.args, **kwargs: _P.kwargs) -> _R:
    """``fn(*args, **kwargs)`` on this event loop, after the calls queued before it, with the
    loop's other work between calls. ``fn`` must be short and must not wait on I/O other than
    a local SQLite read."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[_R] = loop.create_future()
    w = _workers.get(loop)
    if w is None:
        w = _workers[loop] = _LoopWorker(loop)
    w.queue.append((fut, lambda: fn(*args, **kwargs)))
    return await fut
