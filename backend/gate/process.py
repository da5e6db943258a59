"""The gate as a process of the service's (layer: backend gate).

Spawned (not forked: the service has threads) with the control process's long-lived e-stop
flag, so that it stops whichever control process runs, across restarts. It ends with the
service (a parent-watch thread) and is stopped with it.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from typing import Any

from backend.gate.app import GateConfig, StopFlag, gate_main

__all__ = ["Gate", "GateError"]

_log = logging.getLogger(__name__)


class GateError(RuntimeError):
    """The gate could not start (the message says what to change)."""


class Gate:
    """The running gate process (see the module docstring)."""

    def __init__(self, cfg: GateConfig, flag: StopFlag) -> None:
        self.cfg = cfg
        self._flag = flag
        self._ctx = multiprocessing.get_context("spawn")
        self._process: Any = None

    def start(self, timeout_s: float = 30.0) -> None:
        """Start it and wait until it listens.

        Raises:
            GateError: it did not listen within ``timeout_s`` (e.g. its port is taken).
        """
        ready = self._ctx.Event()
        self._process = self._ctx.Process(
            target=gate_main, args=(self.cfg, self._flag, ready), name="estop-gate", daemon=True
        )
        self._process.start()
        deadline = time.monotonic() + timeout_s
        while not ready.wait(0.05):
            if not self._process.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise GateError(
                    f"the e-stop gate could not listen on {self.cfg.host}:{self.cfg.port} "
                    "(is the port taken? set REHAB_GATE_PORT to a free one, or "
                    "REHAB_GATE_ENABLED=false to run without it)"
                )
        _log.info("e-stop gate listening on %s:%d", self.cfg.host, self.cfg.port)

    @property
    def alive(self) -> bool:
        return self._process is not None and bool(self._process.is_alive())

    def stop(self) -> None:
        p = self._process
        if p is None:
            return
        if p.is_alive():
            p.terminate()
            p.join(5.0)
            if p.is_alive():
                p.kill()
                p.join(5.0)
        self._process = None
