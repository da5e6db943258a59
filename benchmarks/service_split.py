"""What serving REST from two processes could at best give on this machine (bounded, loopback).

The figure it answers: would splitting the service into several processes (one owning the
robot, the others answering REST) bring the closed-loop REST latency of
``benchmarks/service.py`` under its target? It measures the *idealised* split, an upper
bound that no real split reaches: two independent services, with nothing forwarded between
them and no state shared.

* **A**: ``python -m backend`` with the simulated arm and one running session (recording,
  heartbeats), as in ``benchmarks/service.py``;
* **B**: a second ``python -m backend`` with the robot disabled and its own copy of the data
  (a therapist, 20 patients, a prescription, a session).

Three rounds of ``--seconds`` each, with ``--clients`` closed-loop REST clients on the four
endpoints of ``benchmarks/service.py`` (raw HTTP/1.1 keep-alive, in processes of their own):
all on A; half on A and half on B; all on A again. It prints the requests served per second,
p50/p99 latency over all, each service's CPU share and the machine's speed at that moment
(``python_speed_ms``: the target's speed drifts by a fifth or more from minute to minute).

Run: ``.venv/bin/python benchmarks/service_split.py [--seconds 8] [--clients 20]``.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

import service as svc  # the sibling benchmark: same clients, same endpoints


def _clients_main(job: svc.RestJob, results: Any) -> None:
    lat, errors, _busy = asyncio.run(svc._rest_clients(job))
    results.put((lat, errors))


async def run_round(jobs: list[svc.RestJob]) -> tuple[list[float], int]:
    """Every job's clients in a process of its own, at once; their latencies and errors."""
    ctx = multiprocessing.get_context("spawn")
    results: Any = ctx.Queue()
    procs = [ctx.Process(target=_clients_main, args=(j, results)) for j in jobs]
    for p in procs:
        p.start()
    out = [await asyncio.to_thread(results.get, True, 300) for _ in procs]
    for p in procs:
        await asyncio.to_thread(p.join, 10)
    latencies = [x for lat, _ in out for xs in lat.values() for x in xs]
    return latencies, sum(e for _, e in out)


PLAIN = {"REHAB_ROBOT": "disabled", "REHAB_SECRET_KEY": secrets.token_urlsafe(48)}
"""Service B's settings: no robot (a secret key is then required)."""

Where = tuple[str, dict[str, str], str, str]
"""(URL, therapist's headers, patient id, session id) of one service."""


async def rounds(args: argparse.Namespace, a: Where, b: Where, pids: tuple[int, int]) -> None:
    """The three rounds, one line each."""
    half = max(1, args.clients // 2)
    plans: list[tuple[str, list[tuple[Where, int]]]] = [
        (f"{args.clients} clients on A", [(a, args.clients)]),
        (f"{half} on A + {args.clients - half} on B", [(a, half), (b, args.clients - half)]),
        (f"{args.clients} clients on A (again)", [(a, args.clients)]),
    ]
    print(f"\n  {'round':28s} {'req/s':>7s} {'p50 ms':>7s} {'p99 ms':>7s}   CPU A / B   speed")
    for name, plan in plans:
        jobs = [
            svc.rest_job(
                *where, clients=n, rate_hz=0.0, max_per_endpoint=10**7, seconds=args.seconds
            )
            for where, n in plan
        ]
        cpu0 = [svc.cpu_s(p) for p in pids]
        t0 = time.monotonic()
        lat, errors = await run_round(jobs)
        wall = time.monotonic() - t0
        share = [(svc.cpu_s(p) - c0) / args.seconds for p, c0 in zip(pids, cpu0, strict=True)]
        lat.sort()
        n = len(lat)
        p99 = lat[min(n - 1, int(0.99 * n))]
        print(
            f"  {name:28s} {n / args.seconds:7.0f} {1e3 * lat[n // 2]:7.1f} {1e3 * p99:7.1f}"
            f"   {share[0]:.2f} / {share[1]:.2f}   {svc.python_speed_ms():.1f} ms"
            f"   ({errors} errors, {wall:.1f} s)"
        )


async def run(args: argparse.Namespace) -> None:
    with (
        tempfile.TemporaryDirectory(prefix="rehab-split-a-") as ta,
        tempfile.TemporaryDirectory(prefix="rehab-split-b-") as tb,
        svc.running_service(Path(ta), rate_hz=500.0) as (url_a, pid_a),
    ):
        await asyncio.sleep(1.0)
        bench = svc.Bench(url_a, pid_a, clients=args.clients, seconds=args.seconds, requests=1)
        async with httpx.AsyncClient(base_url=bench.api, timeout=30) as c:
            await bench.setup(c)
            stop = asyncio.Event()
            hb = asyncio.create_task(bench.heartbeats(c, stop))
            with svc.running_service(Path(tb), rate_hz=500.0, env=PLAIN) as (url_b, pid_b):
                async with httpx.AsyncClient(base_url=url_b + "/api", timeout=30) as c_b:
                    b = (url_b, *await svc.seed(c_b))
                a = (url_a, bench.headers, bench.pid, bench.sid)
                await rounds(args, a, b, (pid_a, pid_b))
            stop.set()
            await hb
    print(
        "\n  (an upper bound of any split: B forwards nothing to A and shares no state with it; "
        "the target of benchmarks/service.py is p99 < 50 ms)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="per round (2 ... 60)")
    ap.add_argument("--clients", type=int, default=20, help="closed-loop REST clients (2 ... 200)")
    args = ap.parse_args()
    args.seconds = min(max(args.seconds, 2.0), 60.0)
    args.clients = min(max(args.clients, 2), 200)
    print("two-process split, idealised (loopback; the clients share the machine)")
    print(f"  os.cpu_count() = {os.cpu_count()}; load average {os.getloadavg()[0]:.2f}")
    asyncio.run(run(args))


if __name__ == "__main__":
    main()
