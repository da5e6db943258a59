"""Benchmark the stiffness mapper: prints figures, asserts nothing.

    .venv/bin/python benchmarks/mapper.py [--repeat N]

Figures: one mapping call (joint stiffness for one pose, and the full analysed prescription),
a 1-degree grid over the joint limits, and a 10^6-pose map, each against a plain per-pose
Python loop of the same math (the loop for 10^6 poses is timed on a sample and extrapolated;
the output says so).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from backend.stiffness import Axis, Method, joint_stiffness, map_stiffness, workspace_map
from backend.stiffness.maps import grid_over_limits
from hardware.arm import DEFAULT_GEOMETRY as G

K = np.diag([1500.0, 1500.0])
D = np.array([0.0, 0.03])


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """Smallest wall time of ``repeat`` runs, seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def per_call_s(fn: Callable[[], object], n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def loop_over(q: np.ndarray, method: Method) -> None:
    for pose in q.reshape(-1, 2):
        joint_stiffness(G, pose, K, D, method)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="runs per figure (best is reported)")
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} "
        f"python {platform.python_version()} numpy {np.__version__}"
    )
    q0 = np.radians([30.0, 30.0])
    for method in Method:
        one = per_call_s(partial(joint_stiffness, G, q0, K, D, method), 5000)
        full = per_call_s(partial(map_stiffness, G, q0, K, D, method), 500)
        print(
            f"one mapping call   {method.value:7s} joint stiffness {one * 1e6:7.1f} us   "
            f"full prescription (profile + feasibility) {full * 1e6:7.1f} us"
        )
    t1, t2 = grid_over_limits(G, math.radians(1.0))
    grid = np.stack(np.meshgrid(t1, t2, indexing="ij"), axis=-1)
    for method in Method:
        vec = best_of(
            partial(
                workspace_map,
                G,
                method,
                kx_n_per_m=1500.0,
                ky_n_per_m=1500.0,
                axis=Axis.Y,
                theta1_rad=t1,
                theta2_rad=t2,
            ),
            args.repeat,
        )
        loop = best_of(partial(loop_over, grid, method), 1)
        print(
            f"1-degree grid      {method.value:7s} {grid.size // 2} poses  map {vec * 1e3:7.2f} ms"
            f"   per-pose loop {loop * 1e3:8.1f} ms   ratio {loop / vec:6.0f}x"
        )
    side = np.linspace(-0.5, 1.55, 1000)
    big = np.stack(np.meshgrid(side, side, indexing="ij"), axis=-1)
    sample = big.reshape(-1, 2)[:: big.size // 2 // 5000][:5000]
    for method in Method:
        vec = best_of(
            partial(
                workspace_map,
                G,
                method,
                kx_n_per_m=1500.0,
                ky_n_per_m=1500.0,
                axis=Axis.Y,
                theta1_rad=side,
                theta2_rad=side,
            ),
            max(1, args.repeat // 2),
        )
        loop = best_of(partial(loop_over, sample, method), 1) * (big.size // 2) / len(sample)
        print(
            f"10^6 poses         {method.value:7s} map {vec:6.3f} s   per-pose loop "
            f"{loop:7.1f} s (extrapolated from {len(sample)} poses)   ratio {loop / vec:5.0f}x"
        )


if __name__ == "__main__":
    main()
