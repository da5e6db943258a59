"""Services started by tests, and their robust end (test helpers).

:func:`spawn_service` starts ``python -m backend`` as the leader of its own process group
(its control process joins that group) and asks the kernel to send it SIGTERM when the test
process dies (``PR_SET_PDEATHSIG``), so a test run that is itself killed leaves no service
behind. :func:`end_service` stops it the normal way (SIGTERM: the service stops its control
process through the safe state), then kills whatever is left of its group.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

__all__ = ["children", "end_service", "spawn_service"]

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def spawn_service(
    args: Sequence[str] = (),
    *,
    env: dict[str, str],
    cwd: Path | None = None,
    stdout: int | IO[Any] | None = None,
    stderr: int | IO[Any] | None = None,
    text: bool = False,
) -> subprocess.Popen[Any]:
    """``python -m backend *args`` in its own process group, ended with the test process."""
    return subprocess.Popen(
        [sys.executable, "-m", "backend", *args],
        env=env,
        cwd=cwd,
        stdout=stdout,
        stderr=stderr,
        text=text,
        start_new_session=True,
        preexec_fn=_die_with_parent,
    )


def end_service(proc: subprocess.Popen[Any], *, grace_s: float = 30.0) -> None:
    """SIGTERM the service and wait ``grace_s``, then SIGKILL it and everything left in its
    process group (e.g. its control process when the service itself was killed)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out
