"""The control process ends by itself when the service that spawned it is killed (kill -9), so
it never keeps the CAN bus while a restarted service starts another one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

SCRIPT = textwrap.dedent(
    """
    import sys, time
    from backend.control import ControlClient, ControlConfig, SimArmConfig

    if __name__ == "__main__":
        client = ControlClient(ControlConfig(arm=SimArmConfig(channel="parent-death"))).start()
        print(client._process.pid, flush=True)
        time.sleep(600)
    """
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as ended
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_control_process_exits_when_its_parent_is_killed() -> None:
    service = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, text=True)
    try:
        assert service.stdout is not None
        control_pid = int(service.stdout.readline())
        assert _alive(control_pid)
        service.send_signal(signal.SIGKILL)
        service.wait(timeout=10)
        deadline = time.monotonic() + 30
        while _alive(control_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(control_pid), "the control process outlived the service"
    finally:
        if service.poll() is None:
            service.kill()
