"""Benchmark of the control loop: two simulated motors over the virtual bus (layer: benchmarks).

For 500 Hz and 1 kHz, idle and while a second process loads the CPU, the spawned control
process runs the hybrid controller (armed, at (30°, 30°), 1500 N/m) and the black box is
analysed: achieved rate, period error p50/p99/p99.9 (cycle start − deadline), missed-deadline
share (overruns + skipped deadlines over deadlines), CPU share of the control process;
then e-stop latency (request → the cycle that puts the zero-gain frames on the bus; an upper
bound: cycle start + that cycle's work), the bus load against 1 Mbit/s (4 frames a cycle,
111–135 bits each), and the CPU time the hypervisor stole while the loop was measured (on a VM
a descheduled vCPU misses deadlines whatever the process's priority). The last two columns
split the run into 0.5 s bins by /proc/stat's steal counter: the share of the time in bins
with no stolen tick, and the missed-deadline share in those bins alone (a tick is 10 ms, so
shorter steals still fall in them). After each case a **null loop** runs as long, under the
same load: a process with the same scheduling and sleep strategy that does nothing in its
cycles. Its missed deadlines are the machine's (timer wake-ups, the hypervisor): the loop
cannot do better than the platform it runs on.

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
from backend.control.loop import _sleep_until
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


def _null_loop(loop: LoopConfig, seconds: float, out: multiprocessing.Queue[str]) -> None:
    """The platform's own figure: a process with the control process's scheduling and sleep
    strategy (``_sleep_until``: sleep, then spin ``spin_s``) that does nothing each cycle.
    Its missed deadlines are the machine's (timer wake-ups, the hypervisor), not the loop's.
    Puts "missed_share p99_ms p999_ms realtime(0/1)" on ``out``."""
    realtime = 0
    if loop.realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop.realtime_priority))
            realtime = 1
        except OSError:  # reported: the figures are then of normal scheduling
            realtime = 0
    clock = time.monotonic
    period, tol = loop.period_s, loop.tolerance_s
    lateness: list[float] = []
    skipped = 0
    next_due = clock() + period
    t_end = next_due + seconds
    while next_due < t_end:
        _sleep_until(next_due, loop.spin_s, clock)
        start = clock()
        lateness.append(start - next_due)
        next_due += period
        if start > next_due:
            k = math.ceil((start - next_due) / period)
            skipped += k
            next_due += k * period
    late = np.asarray(lateness)
    missed = (int(np.sum(late > tol)) + skipped) / (len(late) + skipped)
    p99, p999 = np.percentile(late, 99) * 1e3, np.percentile(late, 99.9) * 1e3
    out.put(f"{missed} {p99} {p999} {realtime}")


def null_loop_figures(loop: LoopConfig, seconds: float, load: bool) -> tuple[float, float, float]:
    """(missed share, p99 ms, p99.9 ms) of ``_null_loop`` in a spawned process, with the CPU
    burner running when ``load``."""
    ctx = multiprocessing.get_context("spawn")
    out: multiprocessing.Queue[str] = ctx.Queue()
    burner = ctx.Process(target=_burn, daemon=True) if load else None
    if burner is not None:
        burner.start()
    proc = ctx.Process(target=_null_loop, args=(loop, seconds, out), daemon=True)
    proc.start()
    try:
        missed, p99, p999, realtime = (float(x) for x in out.get(timeout=seconds + 30.0).split())
    finally:
        proc.join(5.0)
        if burner is not None:
            burner.terminate()
            burner.join(2.0)
    if loop.realtime_priority is not None and not realtime:
        print("  [null loop: real-time priority refused, normal scheduling]")
    return missed, p99, p999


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
    steal_free_share: float
    """Share of the measured time in ``STEAL_BIN_S`` bins in which /proc/stat counted no
    stolen tick (on any CPU)."""
    missed_steal_free: float
    """Missed-deadline share over those bins only: what the software and the kernel do when
    the hypervisor leaves the machine alone (NaN: no such bin)."""
    null_missed_share: float = math.nan
    null_err_p99_ms: float = math.nan
    null_err_p999_ms: float = math.nan
    """The same figures of a loop that does nothing (``_null_loop``), run right after."""


def _steal_ticks() -> int:
    """Stolen CPU time of the machine so far, in clock ticks (``/proc/stat``, the 8th field of
    "cpu"; a tick is 1 / ``SC_CLK_TCK`` s, 10 ms on Linux)."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])


def _steal_s() -> float:
    """Stolen CPU seconds of the machine so far."""
    return _steal_ticks() / os.sysconf("SC_CLK_TCK")


#: Bins of the steal split: short enough that most bins of a run are steal-free, long
#: enough to hold many cycles (a bin with no stolen tick had less than ~10 ms stolen).
STEAL_BIN_S = 0.5


def _sample_steal(samples: list[tuple[float, int]], stop: threading.Event) -> None:
    """(monotonic s, stolen ticks) every STEAL_BIN_S until ``stop``."""
    next_s = time.monotonic()
    while not stop.is_set():
        samples.append((time.monotonic(), _steal_ticks()))
        next_s += STEAL_BIN_S
        stop.wait(max(next_s - time.monotonic(), 0.0))
    samples.append((time.monotonic(), _steal_ticks()))


def missed_in_steal_free_bins(
    t_start_s: np.ndarray,
    late: np.ndarray,
    period_s: float,
    samples: list[tuple[float, int]],
) -> tuple[float, float]:
    """``(share of time steal-free, missed share in steal-free bins)``.

    A bin between two steal samples is steal-free when the tick count did not move; its
    deadlines are its duration over the period, its misses the late cycles started in it plus
    the deadlines no cycle started for (skipped).
    """
    t = np.array([x[0] for x in samples])
    ticks = np.array([x[1] for x in samples])
    free_time = total_time = deadlines = misses = 0.0
    for i in range(len(samples) - 1):
        in_bin = (t_start_s >= t[i]) & (t_start_s < t[i + 1])
        n = int(np.sum(in_bin))
        if n == 0:
            continue
        duration = float(t[i + 1] - t[i])
        total_time += duration
        if ticks[i + 1] != ticks[i]:
            continue
        free_time += duration
        expected = duration / period_s
        deadlines += expected
        misses += int(np.sum(late[in_bin])) + max(expected - n, 0.0)
    share = free_time / total_time if total_time else math.nan
    return share, (misses / deadlines if deadlines else math.nan)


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
        steal_samples: list[tuple[float, int]] = []
        sampler_stop = threading.Event()
        sampler = threading.Thread(
            target=_sample_steal, args=(steal_samples, sampler_stop), daemon=True
        )
        sampler.start()
        rows_list = []
        while time.monotonic() - t0 < seconds:
            time.sleep(0.2)
            rows_list.extend(client.drain_blackbox())
        sampler_stop.set()
        sampler.join()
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
        late_rows = rows["period_error_s"] > config.loop.tolerance_s
        late = int(np.sum(late_rows))
        missed = (late + max(deadlines - len(rows), 0.0)) / deadlines
        free_share, missed_free = missed_in_steal_free_bins(
            rows["t_cycle_start_s"], late_rows, period, steal_samples
        )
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
        free_share,
        missed_free,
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
        f" {'steal-free: time':>16} {'missed':>7}"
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
            null = null_loop_figures(
                LoopConfig(
                    rate_hz=rate,
                    realtime_priority=None if args.normal_scheduling else 40,
                ),
                args.seconds,
                loaded,
            )
            r = dataclasses.replace(
                r, null_missed_share=null[0], null_err_p99_ms=null[1], null_err_p999_ms=null[2]
            )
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
                f" {r.steal_free_share * 100:15.0f}% {r.missed_steal_free * 100:6.2f}%"
                + (f"  faults {r.faults}" if r.faults else ""),
                flush=True,
            )
            print(
                f"{'':6} {'':5} {'null loop':>9} {'':8} {r.null_err_p99_ms:6.3f}m "
                f"{r.null_err_p999_ms:6.3f}m {r.null_missed_share * 100:6.2f}%",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
