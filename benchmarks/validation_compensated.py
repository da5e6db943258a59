"""Benchmark: identification and compensation on the non-ideal simulated rig, transmission
drawn per seed (layer: benchmarks; prints figures).

    .venv/bin/python benchmarks/validation_compensated.py [RUN_ROOT] [--seeds 1 2 3]
        [--methods paper secant hybrid compensated] [--step-mm 2] [--cycles 3]

Per seed: a ``nonideal-drawn`` rig (backlash, structure stiffness, friction drawn from the
seed; the identification never sees them), the transmission identified on it
(:func:`backend.validation.identification.identify_transmission`, printed against the truth
for the reader only), then Table I (or the reduced protocol the options give) with each
method, the + and − slopes over designated, the compensated method's infeasible
prescriptions with their reasons, and one HTML report per seed whose comparison section holds
every method. The default is the paper's whole protocol (2 mm steps, 3 cycles): minutes of CPU
per method and seed; ``--step-mm 5 --cycles 1`` is a quick look.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

from backend.stiffness import Method
from backend.validation.identification import IdentificationProtocol, identify_transmission
from backend.validation.presets import SimPreset, drawn_nonideal_plant, sim_rig_config
from backend.validation.protocol import TABLE_I, AnyMethod, parse_method
from backend.validation.report import criterion, write_report
from backend.validation.rig import SimRig
from backend.validation.runner import RunResult, run_protocol
from backend.validation.transmission_file import save_transmission, transmission_file


def _print_identification(seed: int, root: Path, ident_poses: int) -> Path:
    rig = SimRig(sim_rig_config(SimPreset.NONIDEAL_DRAWN, seed=seed), description="drawn")
    poses = IdentificationProtocol().poses_rad[-ident_poses:]
    t0 = time.perf_counter()
    try:
        result = identify_transmission(rig, IdentificationProtocol(poses_rad=poses))
    finally:
        rig.close()
    wall = time.perf_counter() - t0
    path = save_transmission(
        root / f"seed{seed}" / "transmission.json",
        transmission_file(result, rig={"preset": "nonideal-drawn", "seed": seed}),
    )
    truth = drawn_nonideal_plant(seed)
    kt = truth.transmission_stiffness_nm_per_rad
    print(
        f"\n== seed {seed}: identification {result.rig_time_s:.1f} s simulated, "
        f"{wall:.1f} s wall -> {path}"
    )
    print(
        f"{'joint':5s} {'c mrad/Nm':>10s} {'true':>7s} {'b mrad':>7s} {'true':>6s} "
        f"{'Coul Nm':>7s} {'true':>5s} {'visc':>6s} {'true':>6s}"
    )
    for i, fit in enumerate(result.joints):
        t = fit.transmission
        l_i = (truth.geometry.l1_m, truth.geometry.l2_m)[i]
        c_true = 1.0 / kt[i] + 1.0 / (truth.pin_stiffness_n_per_m * l_i**2)  # incl. the pin
        visc_true = truth.viscous_nm_s_per_rad[i] + truth.link_viscous_nm_s_per_rad[i]
        print(
            f"{i + 1:5d} {t.compliance_rad_per_nm * 1e3:10.4f} {c_true * 1e3:7.4f} "
            f"{t.backlash_rad * 1e3:7.2f} {truth.backlash_rad[i] * 1e3:6.2f} "
            f"{t.coulomb_nm:7.3f} {truth.coulomb_nm[i]:5.2f} "
            f"{t.viscous_nm_s_per_rad:6.3f} {visc_true:6.3f}"
        )
    return path


def _run(seed: int, method: AnyMethod, run_dir: Path, args: argparse.Namespace) -> RunResult:
    from backend.validation.transmission_file import load_transmission

    changes: dict[str, object] = {"method": method, "name": f"Table I, {method.value}"}
    if args.step_mm is not None:
        changes["step_m"] = args.step_mm * 1e-3
    if args.cycles is not None:
        changes["cycles"] = args.cycles
    if args.stiffness:
        changes["stiffnesses_n_per_m"] = tuple(args.stiffness)
    protocol = dataclasses.replace(TABLE_I, **changes)  # type: ignore[arg-type]
    transmission = load_transmission(args.root / f"seed{seed}" / "transmission.json")
    rig = SimRig(sim_rig_config(SimPreset.NONIDEAL_DRAWN, seed=seed), description="drawn")
    try:
        return run_protocol(protocol, rig, run_dir=run_dir, transmission=transmission)
    finally:
        rig.close()


def main() -> None:
    """Parse arguments, identify and run."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("root", nargs="?", type=Path, default=Path("validation-runs/compensated"))
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    p.add_argument(
        "--methods",
        nargs="+",
        default=[Method.PAPER.value, "compensated"],
        help="paper secant hybrid compensated",
    )
    p.add_argument("--step-mm", type=float)
    p.add_argument("--cycles", type=int)
    p.add_argument("--stiffness", nargs="+", type=float)
    p.add_argument("--ident-poses", type=int, choices=[1, 2], default=2)
    args = p.parse_args()
    methods = [parse_method(m) for m in args.methods]
    for seed in args.seeds:
        _print_identification(seed, args.root, args.ident_poses)
        runs: dict[str, RunResult] = {}
        for method in methods:
            t0 = time.perf_counter()
            runs[method.value] = _run(seed, method, args.root / f"seed{seed}" / method.value, args)
            r = runs[method.value]
            print(
                f"   {method.value}: {r.rig_time_s:.0f} s simulated in "
                f"{time.perf_counter() - t0:.0f} s wall"
            )
        head = " ".join(f"{m.value[:11]:>15s}" for m in methods)
        print(f"{'test':22s} {head}    (+/k  -/k per method; * = criterion not met)")
        first = runs[methods[0].value]
        for i, t in enumerate(first.tests):
            cells = []
            for m in methods:
                u = runs[m.value].tests[i]
                a = u.analysis
                if a is None:
                    cells.append(f"{'infeasible':>15s}")
                    continue
                k = u.spec.k_n_per_m
                flag = " " if criterion(u).passed else "*"
                cells.append(f"{a.plus.slope / k:7.3f} {a.minus.slope / k:6.3f}{flag}")
            print(f"{t.spec.test_id:22s} {' '.join(cells)}")
        for m in methods:
            for u in runs[m.value].tests:
                if u.analysis is None:
                    print(f"   {m.value} {u.spec.test_id}: {u.status.value}: {u.message}")
        done = [
            u.analysis
            for u in runs[methods[-1].value].tests
            if u.analysis is not None and math.isfinite(u.analysis.plus.slope)
        ]
        if done:
            worst = max(
                max(
                    abs(a.plus.slope / u.spec.k_n_per_m - 1),
                    abs(a.minus.slope / u.spec.k_n_per_m - 1),
                )
                for u in runs[methods[-1].value].tests
                if (a := u.analysis) is not None
            )
            print(
                f"   {methods[-1].value}: worst |slope/k - 1| over both sides {worst * 100:.2f} %"
            )
        main_dir = args.root / f"seed{seed}" / methods[-1].value
        others = [args.root / f"seed{seed}" / m.value for m in methods[:-1]]
        print(f"   report: {write_report(main_dir, compare=others, map_step_deg=2.0)}")


if __name__ == "__main__":
    main()
