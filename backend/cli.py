"""Command-line tool for researchers: ``rehab-stiffness`` (layer: backend, UI edge).

Degrees appear here, at the edge; everything underneath is SI and radians.

    rehab-stiffness map --q-deg 30 30 --kx 1500 --ky 1500 --d-mm 0 30 --method paper
    rehab-stiffness map ... --json
    rehab-stiffness maps --kx 1000 --ky 1000 --method paper --step-deg 1 --out maps-out/
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from backend.app.api.convert import mapping_public
from backend.stiffness import (
    Axis,
    ClinicCaps,
    Method,
    WorkspaceMap,
    grid_over_limits,
    map_stiffness,
    stiffness_matrix,
    workspace_map,
)
from hardware.arm import DEFAULT_GEOMETRY, ArmGeometry


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rehab-stiffness",
        description="Map endpoint stiffness to joint stiffness and draw workspace maps.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("map", help="map one prescription (table, or JSON with --json)")
    m.add_argument(
        "--q-deg",
        nargs=2,
        type=float,
        required=True,
        metavar=("T1", "T2"),
        help="reference pose theta1 theta2, degrees",
    )
    m.add_argument("--kx", type=float, required=True, help="k_x, N/m")
    m.add_argument("--ky", type=float, required=True, help="k_y, N/m")
    m.add_argument("--kxy", type=float, default=0.0, help="k_xy, N/m (default 0)")
    m.add_argument(
        "--d-mm",
        nargs=2,
        type=float,
        default=[30.0, 0.0],
        metavar=("DX", "DY"),
        help="predicted endpoint displacement, mm (default 30 0)",
    )
    m.add_argument("--method", choices=[x.value for x in Method], default="paper")
    m.add_argument("--json", action="store_true", help="print the full result as JSON")
    g = sub.add_parser("maps", help="draw the paper's Figs. 2-5 as PNG files")
    g.add_argument("--kx", type=float, default=1000.0, help="k_x, N/m (default 1000)")
    g.add_argument("--ky", type=float, default=1000.0, help="k_y, N/m (default 1000)")
    g.add_argument("--kxy", type=float, default=0.0, help="k_xy, N/m (default 0)")
    g.add_argument("--method", choices=[x.value for x in Method], default="paper")
    g.add_argument("--d-mm", type=float, default=30.0, help="displacement, mm (default 30)")
    g.add_argument("--step-deg", type=float, default=1.0, help="grid step, degrees (default 1)")
    g.add_argument("--out", type=Path, default=Path("maps-out"), help="output folder")
    return p


def _print_table(result_json: dict[str, object], q_deg: Sequence[float]) -> None:
    r = result_json

    def fmt(v: object) -> str:
        return "undefined" if v is None else f"{float(v):.2f}"  # type: ignore[arg-type]

    kt = r["k_theta_nm_per_rad"]
    dq = r["delta_q_rad"]
    prof = r["force_profile"]
    if not (isinstance(kt, list) and isinstance(dq, list) and isinstance(prof, dict)):
        raise TypeError("the mapping result lacks its joint stiffness, deflection or profile")
    lines = [
        f"method                {r['method']}",
        f"pose                  theta1 = {q_deg[0]:.2f} deg, theta2 = {q_deg[1]:.2f} deg",
        f"k_theta1 / k_theta2   {fmt(kt[0])} / {fmt(kt[1])} N·m/rad",
        f"predicted d_theta     {math.degrees(dq[0]):.3f} / {math.degrees(dq[1]):.3f} deg",
        f"worst direction error {fmt(100 * r['worst_error']) if r['worst_error'] is not None else 'undefined'} %",  # type: ignore[operator]  # noqa: E501
        f"stiffness + side      {prof['k_plus_n_per_m']:.1f} N/m "
        f"(designated {prof['k_designated_n_per_m']:.1f} N/m)",
        f"stiffness - side      {prof['k_minus_n_per_m']:.1f} N/m "
        f"(asymmetry {100 * prof['asymmetry']:.2f} %)",
        f"feasible              {'yes' if r['feasible'] else 'NO'}",
    ]
    violations = r["violations"]
    if not isinstance(violations, list):
        raise TypeError("the mapping result's violations are not a list")
    lines += [f"  - {v['limit']}: {v['message']}" for v in violations]
    print("\n".join(lines))


def _cmd_map(args: argparse.Namespace) -> int:
    q_deg = args.q_deg
    result = map_stiffness(
        DEFAULT_GEOMETRY,
        np.radians(q_deg),
        stiffness_matrix(args.kx, args.ky, args.kxy),
        np.array(args.d_mm) / 1000.0,
        Method(args.method),
    )
    body = mapping_public(result).model_dump(mode="json")
    if args.json:
        print(json.dumps(body, indent=2))
    else:
        _print_table(body, q_deg)
    return 0


def compute_maps_with_progress(
    geometry: ArmGeometry,
    method: Method,
    axis: Axis,
    *,
    kx: float,
    ky: float,
    kxy: float,
    displacement_m: float,
    step_rad: float,
    rows_per_chunk: int = 32,
) -> WorkspaceMap:
    """Compute a map in chunks of theta1 rows so a progress bar can show progress."""
    t1, t2 = grid_over_limits(geometry, step_rad)
    caps = ClinicCaps()
    parts: list[WorkspaceMap] = []
    label = f"{method.value} {axis.value.upper()}"
    for start in tqdm(range(0, t1.size, rows_per_chunk), desc=label, unit="chunk", file=sys.stderr):
        parts.append(
            workspace_map(
                geometry,
                method,
                kx_n_per_m=kx,
                ky_n_per_m=ky,
                kxy_n_per_m=kxy,
                axis=axis,
                displacement_m=displacement_m,
                theta1_rad=t1[start : start + rows_per_chunk],
                theta2_rad=t2,
                caps=caps,
            )
        )
    first = parts[0]
    return (
        WorkspaceMap(
            method=method,
            axis=axis,
            displacement_m=displacement_m,
            theta1_rad=t1,
            theta2_rad=t2,
            k_theta_nm_per_rad=np.concatenate([p.k_theta_nm_per_rad for p in parts]),
            ratio_per_m2=np.concatenate([p.ratio_per_m2 for p in parts]),
            worst_error=np.concatenate([p.worst_error for p in parts]),
            singular=np.concatenate([p.singular for p in parts]),
            unreachable=np.concatenate([p.unreachable for p in parts]),
            infeasible=np.concatenate([p.infeasible for p in parts]),
            worst_error_ideal=np.concatenate([p.worst_error_ideal for p in parts]),
        )
        if len(parts) > 1
        else first
    )


def _cmd_maps(args: argparse.Namespace) -> int:
    from backend.plots.maps import PAPER_FIGURE, draw_ratio_map

    stiffness_matrix(args.kx, args.ky, args.kxy)  # validate before any work
    method = Method(args.method)
    written = []
    for axis in (Axis.X, Axis.Y):
        m = compute_maps_with_progress(
            DEFAULT_GEOMETRY,
            method,
            axis,
            kx=args.kx,
            ky=args.ky,
            kxy=args.kxy,
            displacement_m=args.d_mm / 1000.0,
            step_rad=math.radians(args.step_deg),
        )
        for joint in (0, 1):
            fig = PAPER_FIGURE[(axis, joint)]
            name = f"fig{fig}_{method.value}_{axis.value}_ktheta{joint + 1}.png"
            written.append(draw_ratio_map(m, joint, args.out / name))
    for path in written:
        print(path)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 with a message for bad input)."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "map":
            return _cmd_map(args)
        return _cmd_maps(args)
    except ValueError as exc:
        print(f"rehab-stiffness: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
