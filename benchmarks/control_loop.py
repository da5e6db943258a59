"""Benchmark of the control loop: two simulated motors over the virtual bus (layer: benchmarks).

For 500 Hz and 1 kHz, idle and while a second process loads the CPU, the spawned control
process runs the hybrid controller (armed, at (30°, 30°), 1500 N/m) and the black box is
analysed: achieved rate, period error p50/p99/p99.9 (cycle start − deadline), missed-deadline
share (overruns + skipped deadlines over deadlines), CPU share of the control process;
then e-stop latency (request → the cycle that puts the zero-gain frames on the bus; an upper
bound: cycle start + that cycle's work), the bus load against 1 Mbit/s (4 frames a cycle,
111–135 bits each), and the CPU time the hypervisor stole while the loop was measured (on a VM
a descheduled vCPU misses deadlines whatever the process's priority).

The control process asks for real-time scheduling (``LoopConfig.realtime_priority``); the
scheduling it was granted is printed first. ``--normal-scheduling`` measures it without (what a
developer machine without CAP_SYS_NICE gets).

    python benchmarks/control_loop.py              # 60 s per case, as the issue asks
    python benchmarks/control_loop.py --seconds 10
    python benchmarks/control_loop.py --seconds 10 --normal-scheduling
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from backend.control import (
    ControlClient,
    ControlConfig,
    LoopConfig,
    Prescription,
    SimArmConfig,
    SupervisorConfig,
)
from backend.control import messages as m
from backend.stiffness import Method, map_stiffness, stiffness_matrix
from hardware.arm import DEFAULT_GEOMETRY

TOKEN = "benchmark"
BITS_PER_FRAME = (111, 135)
FRAMES_PER_CYCLE = 4


def _burn() -> None:
    """CPU load: spin forever (run in a separate process)."""
    x = 0
    while True:
        x = (x * 1103515245 + 12345) % 2**31


def _prescription() -> Prescription:
    q0 = (math.radians(30.0), math.radians(30.0))
    r = map_stiffness(
        DEFAULT_GEOMETRY, q0, stiffness_matrix(1500.0, 1500.0), (0.03, 0.0), Method.HYBRID
    )
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    return Prescription(
        q0_rad=q0,
        k_n_per_m=((1500.0, 0.0), (0.0, 1500.0)),
        method=Method.HYBRID,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.03, 0.0),
    )


@dataclass(frozen=True)
class Result:
    rate_hz: float
    load: bool
    achieved_hz: float
    err_p50_ms: float
    err_p99_ms: float
    err_p999_ms: float
    missed_share: float
    cpu_share: float
    estop_ms: list[float]
    faults: list[str]
    scheduling: str
    steal_share: float
    """CPU time the hypervisor gave other guests while the loop was measured (1.0 = one CPU):
    a VM's vCPU that is not running misses deadlines whatever its priority."""


def _steal_s() -> float:
    """Stolen CPU seconds of the machine so far (``/proc/stat``, the 8th field of "cpu")."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")


def _beat(client: ControlClient, stop: threading.Event) -> None:
    while not stop.is_set():
        client.send(m.Heartbeat(session_token=TOKEN))
        stop.wait(0.05)


def _wait(client: ControlClient, pred, t: float = 20.0) -> m.StateSnapshot:  # type: ignore[no-untyped-def]
    return client.wait_for(pred, timeout_s=t)


def _arm(client: ControlClient) -> None:
    client.send(m.Arm(session_token=TOKEN))
    _wait(client, lambda s: s.armed and s.ramp_progress >= 1.0)
    client.send(m.SetPrescription(session_token=TOKEN, prescription=_prescription()))
    _wait(client, lambda s: s.mode.value == "stiffness_hybrid" and s.ramp_progress >= 1.0)


def run_case(
    rate_hz: float, load: bool, seconds: float, n_estops: int, *, realtime: bool = True
) -> Result:
    loop = LoopConfig(rate_hz=rate_hz)
    config = ControlConfig(
        arm=SimArmConfig(),
        loop=loop if realtime else dataclasses.replace(loop, realtime_priority=None),
        # Measure, do not trip: the overrun watchdog's count/share limits are off here, and the
        # heartbeat lease is long (a real-time control process and the CPU burner can starve
        # this client's heartbeat thread on 2 CPUs).
        supervisor=SupervisorConfig(
            auto_confirm_calibration=True,
            heartbeat_timeout_s=5.0,
            max_consecutive_overruns=10**9,
            overrun_share_max=1.0,
            max_cycle_gap_s=1.0,
        ),
    )
    ctx = multiprocessing.get_context("spawn")
    burner = ctx.Process(target=_burn, daemon=True) if load else None
    if burner is not None:
        burner.start()
    client = ControlClient(config).start()
    stop = threading.Event()
    beat = threading.Thread(target=_beat, args=(client, stop), daemon=True)
    beat.start()
    faults: list[str] = []
    scheduling = "?"
    try:
        _wait(client, lambda s: s.lease_held)
        started = [e for e in client.drain_events() if e.kind is m.EventKind.STARTED]
        if started:
            scheduling = started[0].message
        _arm(client)
        client.drain_blackbox()
        t0, steal0 = time.monotonic(), _steal_s()
        rows_list = []
        while time.monotonic() - t0 < seconds:
            time.sleep(0.2)
            rows_list.extend(client.drain_blackbox())
        steal = (_steal_s() - steal0) / (time.monotonic() - t0)
        s0 = client.latest_state()
        rows_list.extend(client.drain_blackbox())
        if not rows_list:
            raise RuntimeError(f"no black-box rows in {seconds} s (the client was starved?)")
        rows = np.concatenate(rows_list)
        cpu = s0.stats.cpu_share if s0 else math.nan
        span = float(rows["t_cycle_start_s"][-1] - rows["t_cycle_start_s"][0])
        achieved = (len(rows) - 1) / span
        err_ms = np.abs(rows["period_error_s"]) * 1e3
        period = 1.0 / rate_hz
        deadlines = span / period + 1
        late = int(np.sum(rows["period_error_s"] > config.loop.tolerance_s))
        missed = (late + max(deadlines - len(rows), 0.0)) / deadlines
        latencies: list[float] = []
        for _ in range(n_estops):
            client.drain_blackbox()
            t_req = time.monotonic()
            client.send(m.EStop(source="benchmark", issued_monotonic_s=t_req))
            _wait(client, lambda s: not s.armed)
            time.sleep(0.1)
            b = np.concatenate(client.drain_blackbox())
            safe = b[(b["action"] == 2) & (b["t_cycle_start_s"] >= t_req)]  # Action.SAFE_STATE
            if len(safe):
                latencies.append(
                    float(safe["t_cycle_start_s"][0] + safe["work_s"][0] - t_req) * 1e3
                )
            client.send(m.Recover(session_token=TOKEN))
            _wait(client, lambda s: not s.latched_faults)
            _arm(client)
        s1 = client.latest_state()
        if s1 is not None:
            faults = [str(f.code) for f in s1.latched_faults]
    finally:
        stop.set()
        client.stop()
        if burner is not None:
            burner.terminate()
            burner.join(2.0)
    return Result(
        rate_hz,
        load,
        achieved,
        float(np.percentile(err_ms, 50)),
        float(np.percentile(err_ms, 99)),
        float(np.percentile(err_ms, 99.9)),
        missed,
        cpu,
        latencies,
        faults,
        scheduling,
        steal,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--seconds", type=float, default=60.0, help="run time per case, s (60)")
    p.add_argument("--estops", type=int, default=10, help="e-stops measured per case (10)")
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    p.add_argument(
        "--normal-scheduling",
        action="store_true",
        help="run the control process without real-time priority",
    )
    p.add_argument("--no-load", action="store_true", help="only the idle cases")
    args = p.parse_args(argv)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(
        f"{'rate':>6} {'load':>5} {'achieved':>9} {'err p50':>8} {'p99':>7} {'p99.9':>7} "
        f"{'missed':>7} {'cpu':>5} {'e-stop ms (max/mean)':>21} {'bus load':>12} {'steal':>6}"
    )
    printed: set[str] = set()
    for rate in args.rates:
        for loaded in (False,) if args.no_load else (False, True):
            try:
                r = run_case(
                    rate, loaded, args.seconds, args.estops, realtime=not args.normal_scheduling
                )
            except (RuntimeError, TimeoutError) as exc:  # one failed case, not the whole run
                print(f"{rate:6.0f} {'yes' if loaded else 'no':>5}  failed: {str(exc)[:300]}")
                continue
            if r.scheduling not in printed:
                printed.add(r.scheduling)
                print(f"  [{r.scheduling}]")
            lo, hi = (r.achieved_hz * FRAMES_PER_CYCLE * b / 1e6 for b in BITS_PER_FRAME)
            es = (
                f"{max(r.estop_ms):6.2f}/{np.mean(r.estop_ms):5.2f} (n={len(r.estop_ms)})"
                if r.estop_ms
                else "n/a"
            )
            print(
                f"{rate:6.0f} {'yes' if loaded else 'no':>5} {r.achieved_hz:9.1f} "
                f"{r.err_p50_ms:7.3f}m {r.err_p99_ms:6.3f}m {r.err_p999_ms:6.3f}m "
                f"{r.missed_share * 100:6.2f}% {r.cpu_share * 100:4.0f}% {es:>21} "
                f"{lo * 100:4.1f}–{hi * 100:4.1f} % {r.steal_share * 100:5.1f}%"
                + (f"  faults {r.faults}" if r.faults else ""),
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
