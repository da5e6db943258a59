"""``python -m backend.validation``: run the validation experiment and write its report
(layer: backend validation, UI edge; degrees and millimetres appear only here).

    python -m backend.validation run RUN_DIR                      # Table I, ideal simulated rig
    python -m backend.validation run RUN_DIR --preset nonideal --method hybrid
    python -m backend.validation run RUN_DIR --stiffness 500 3000 --cycles 1 --step-mm 5
    python -m backend.validation run RUN_DIR                      # again: resumes, skips done tests
    python -m backend.validation report RUN_DIR                   # RUN_DIR/report/index.html
    python -m backend.validation identify transmission.json --preset nonideal-drawn --seed 4
    python -m backend.validation run RUN_DIR --preset nonideal-drawn --seed 4 \
        --method compensated --transmission transmission.json
    python -m backend.validation report RUN_DIR --compare OTHER_RUN_DIR ...

Ctrl-C cancels safely: the arm goes to the safe state (zero gains, motor mode off), finished
tests and the partial one are kept, and running the same command again resumes.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import logging
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from backend.stiffness import Axis
from backend.stiffness.compensated import COMPENSATED, Transmission
from backend.validation.identification import identify_transmission
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.protocol import TABLE_I, ValidationProtocol, parse_method
from backend.validation.report import write_report
from backend.validation.rig import SimRig
from backend.validation.runner import Progress, RunStatus, run_protocol
from backend.validation.store import RunStore
from backend.validation.transmission_file import (
    load_transmission,
    save_transmission,
    transmission_file,
)

_METHODS = ["paper", "secant", "hybrid", COMPENSATED.value]

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m backend.validation",
        description="Run the paper's stiffness validation experiment and report it.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) a protocol on the simulated rig")
    r.add_argument("run_dir", type=Path, help="run folder (resumed if it holds this protocol)")
    r.add_argument(
        "--preset",
        choices=[s.value for s in SimPreset],
        default=SimPreset.IDEAL.value,
        help="simulated rig: ideal (rigid) or nonideal (backlash, compliance, friction)",
    )
    r.add_argument("--seed", type=int, default=0, help="noise seed (nonideal-drawn: the rig too)")
    r.add_argument("--method", choices=_METHODS, help="default: paper")
    r.add_argument(
        "--transmission", type=Path, help="identified transmission (compensated needs it)"
    )
    r.add_argument("--poses-deg", nargs="+", type=float, metavar="T", help="T1 T2 [T1 T2 ...]")
    r.add_argument("--axes", nargs="+", choices=["x", "y"])
    r.add_argument("--stiffness", nargs="+", type=float, metavar="K", help="N/m")
    r.add_argument("--other-stiffness", type=float, help="non-tested axis, N/m (default: same)")
    r.add_argument("--predicted-mm", type=float, help="mapped displacement, mm (default +30)")
    r.add_argument("--range-mm", type=float)
    r.add_argument("--step-mm", type=float)
    r.add_argument("--cycles", type=int)
    r.add_argument("--settle-s", type=float)
    r.add_argument("--sample-s", type=float)
    r.add_argument("--speed-mm-s", type=float, help="carriage speed, mm/s")
    r.add_argument("--report", action="store_true", help="write the report when done")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    rep = sub.add_parser("report", help="write RUN_DIR/report/index.html")
    rep.add_argument("run_dir", type=Path)
    rep.add_argument("--out", type=Path, help="output folder (default RUN_DIR/report)")
    rep.add_argument("--map-step-deg", type=float, default=1.0)
    rep.add_argument("--compare", nargs="+", type=Path, default=[], help="other run folders")
    ide = sub.add_parser("identify", help="identify the simulated rig's transmission")
    ide.add_argument("out", type=Path, help="the transmission file to write")
    ide.add_argument("--preset", choices=[s.value for s in SimPreset], default="nonideal")
    ide.add_argument("--seed", type=int, default=0)
    return p


def _protocol(args: argparse.Namespace) -> ValidationProtocol:  # noqa: C901 - one flat branch per command-line option
    changes: dict[str, Any] = {}
    if args.method:
        changes["method"] = parse_method(args.method)
    if args.poses_deg:
        if len(args.poses_deg) % 2:
            raise SystemExit("--poses-deg takes pairs: T1 T2 [T1 T2 ...]")
        deg = args.poses_deg
        changes["poses_rad"] = tuple(
            (math.radians(deg[i]), math.radians(deg[i + 1])) for i in range(0, len(deg), 2)
        )
    if args.axes:
        changes["axes"] = tuple(Axis(a) for a in args.axes)
    if args.stiffness:
        changes["stiffnesses_n_per_m"] = tuple(args.stiffness)
    simple = {
        "other_stiffness": ("other_axis_stiffness_n_per_m", 1.0),
        "predicted_mm": ("predicted_displacement_m", 1e-3),
        "range_mm": ("range_m", 1e-3),
        "step_mm": ("step_m", 1e-3),
        "settle_s": ("settle_s", 1.0),
        "sample_s": ("sample_s", 1.0),
        "speed_mm_s": ("carriage_speed_m_per_s", 1e-3),
    }
    for arg, (field, scale) in simple.items():
        value = getattr(args, arg)
        if value is not None:
            changes[field] = value * scale
    if args.cycles is not None:
        changes["cycles"] = args.cycles
    store = RunStore(args.run_dir)
    if store.exists() and not changes:  # resume with the stored protocol
        return ValidationProtocol.from_json(store.read_run()["protocol"])
    base = TABLE_I
    if changes:
        name = "custom (" + ", ".join(sorted(changes)) + ")"
        changes.setdefault("name", name)
    return ValidationProtocol(**{**_fields(base), **changes})


def _fields(p: ValidationProtocol) -> dict[str, Any]:
    return {f: getattr(p, f) for f in p.__dataclass_fields__}


def _software() -> dict[str, Any]:
    info: dict[str, Any] = {"python": sys.version.split()[0]}
    try:
        info["package"] = importlib.metadata.version("rehab-stiffness")
    except importlib.metadata.PackageNotFoundError:
        info["package"] = "unknown"
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
        info["git_commit"] = commit
    except (OSError, subprocess.SubprocessError):
        info["git_commit"] = "unknown"
    return info


def _run(args: argparse.Namespace) -> int:  # noqa: C901 - linear wiring of the run's command-line options
    protocol = _protocol(args)
    transmission: Transmission | None = None
    if args.transmission is not None:
        transmission = load_transmission(args.transmission)
    elif protocol.method is COMPENSATED:
        print("the compensated method needs --transmission FILE (see 'identify')", file=sys.stderr)
        return 2
    preset = SimPreset(args.preset)
    rig = SimRig(sim_rig_config(preset, seed=args.seed), description=preset.value)
    bar: tqdm[Any] | None = None

    def progress(p: Progress) -> None:
        nonlocal bar
        if args.no_progress:
            return
        if bar is None:
            bar = tqdm(total=p.stops_total, unit="stop", dynamic_ncols=True)
        bar.update(p.stops_done - bar.n)
        bar.set_postfix_str(
            f"test {p.test_position}/{p.tests_to_run} {p.test.test_id} sim {p.rig_time_s:.0f} s",
            refresh=False,
        )

    print(
        f"{protocol.name}: {len(protocol.tests())} tests, {len(protocol.stops())} stops each, "
        f"method {protocol.method.value}, simulated rig '{preset.value}' -> {args.run_dir}"
    )
    try:
        result = run_protocol(
            protocol,
            rig,
            run_dir=args.run_dir,
            progress=progress,
            metadata=_software(),
            transmission=transmission,
        )
    except KeyboardInterrupt:  # between tests: the runner had already left the arm safe
        rig.arm.safe_state()
        print("\ncancelled: the arm is in the safe state; run again to resume")
        return 130
    finally:
        if bar is not None:
            bar.close()
        rig.close()
    for t in result.tests:
        a = t.analysis
        line = f"  {t.spec.test_id:22s} {t.status.value:10s}"
        if a is not None:
            k = t.spec.k_n_per_m
            line += (
                f" + {a.plus.slope:7.1f} N/m ({a.plus.slope / k:6.3f})  "
                f"- {a.minus.slope:7.1f} N/m ({a.minus.slope / k:6.3f})  "
                f"hyst {a.hysteresis_j * 1e3:6.2f} mJ"
            )
        elif t.message:
            line += f" {t.message[:90]}"
        print(line)
    if result.skipped:
        print(f"skipped {len(result.skipped)} test(s) completed earlier")
    ratio = result.wall_time_s / result.rig_time_s if result.rig_time_s > 0 else math.nan
    print(
        f"status {result.status.value}: wall time {result.wall_time_s:.1f} s for "
        f"{result.rig_time_s:.1f} s of simulated time ({ratio:.2f} x real time)"
    )
    if result.status is RunStatus.CANCELLED:
        print("cancelled: the arm is in the safe state; run again to resume")
        return 130
    if args.report:
        print(f"report: {write_report(args.run_dir)}")
    return 0


def _identify(args: argparse.Namespace) -> int:
    preset = SimPreset(args.preset)
    rig = SimRig(sim_rig_config(preset, seed=args.seed), description=preset.value)
    try:
        result = identify_transmission(rig)
    finally:
        rig.close()
    content = transmission_file(result, rig={"preset": preset.value, "seed": args.seed})
    save_transmission(args.out, content)
    for i, fit in enumerate(result.joints, 1):
        t = fit.transmission
        print(
            f"joint {i}: compliance {t.compliance_rad_per_nm * 1e3:.4f} mrad/(N m) "
            f"({t.stiffness_nm_per_rad:.0f} N m/rad), backlash {t.backlash_rad * 1e3:.2f} mrad, "
            f"Coulomb {t.coulomb_nm:.3f} N m, viscous {t.viscous_nm_s_per_rad:.3f} N m s/rad"
        )
    print(f"identified in {result.rig_time_s:.1f} s of rig time -> {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.command == "run":
        return _run(args)
    if args.command == "identify":
        return _identify(args)
    for folder in (args.run_dir, *args.compare):
        if not RunStore(folder).exists():
            print(f"{folder} holds no run (no run.json)", file=sys.stderr)
            return 2
    path = write_report(
        args.run_dir, out_dir=args.out, map_step_deg=args.map_step_deg, compare=args.compare
    )
    print(f"report: {path}")
    return 0
