"""Benchmark: the whole default protocol (Table I, 24 tests) on the simulated rig
(layer: benchmarks; prints figures).

    .venv/bin/python benchmarks/validation.py [RUN_ROOT] [--preset ideal|nonideal|both]

Prints, per preset, the wall time against the simulated time (and the process's CPU time,
which does not depend on what else the machine runs), the measured slopes against the
designated stiffness and the mapper's prediction, and writes each run's HTML report.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.protocol import TABLE_I
from backend.validation.report import write_report
from backend.validation.rig import SimRig
from backend.validation.runner import run_protocol


def bench(preset: SimPreset, run_dir: Path) -> None:
    """Run Table I on one preset (resuming ``run_dir`` if it holds a partial run)."""
    rig = SimRig(sim_rig_config(preset), description=preset.value)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    try:
        result = run_protocol(TABLE_I, rig, run_dir=run_dir, metadata={"benchmark": True})
    finally:
        rig.close()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    print(f"\n== {preset.value}: {result.status.value}, {len(result.tests)} tests -> {run_dir}")
    print(
        f"{'test':22s} {'k':>6s} {'+slope':>8s} {'+/k':>6s} {'pred+/k':>7s} "
        f"{'-slope':>8s} {'-/k':>6s} {'pred-/k':>7s} {'R2+':>7s} {'hyst mJ':>8s}"
    )
    for t in result.tests:
        a, k = t.analysis, t.spec.k_n_per_m
        prof = t.mapping["profile"]
        if a is None:
            print(f"{t.spec.test_id:22s} {t.status.value} {t.message[:60]}")
            continue
        print(
            f"{t.spec.test_id:22s} {k:6.0f} {a.plus.slope:8.1f} {a.plus.slope / k:6.3f} "
            f"{prof['k_plus_n_per_m'] / k:7.3f} {a.minus.slope:8.1f} {a.minus.slope / k:6.3f} "
            f"{prof['k_minus_n_per_m'] / k:7.3f} {a.plus.r2:7.4f} {a.hysteresis_j * 1e3:8.2f}"
        )
    print(
        f"simulated {result.rig_time_s:.1f} s in wall {wall:.1f} s "
        f"(wall/sim {wall / result.rig_time_s:.2f}), CPU {cpu:.1f} s "
        f"(CPU/sim {cpu / result.rig_time_s:.2f}); skipped {len(result.skipped)}"
    )
    print(f"report: {write_report(run_dir)}")


def main() -> None:
    """Parse arguments and run the benchmark(s)."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("root", nargs="?", type=Path, default=Path("validation-runs"))
    p.add_argument("--preset", choices=["ideal", "nonideal", "both"], default="both")
    args = p.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.1f}, Python {platform.python_version()}"
    )
    presets = (
        [SimPreset.IDEAL, SimPreset.NONIDEAL] if args.preset == "both" else [SimPreset(args.preset)]
    )
    for preset in presets:
        bench(preset, args.root / f"table1-{preset.value}")


if __name__ == "__main__":
    main()
