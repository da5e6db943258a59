"""The mapper's command-path prediction against the simulated rig, the hybrid law against the
quantisation floor, and feasibility over the envelope (prints figures, asserts nothing).

    python benchmarks/mapper_command_path.py            # all three parts, default sizes
    python benchmarks/mapper_command_path.py --part rig --rig-n 6
    python benchmarks/mapper_command_path.py --part floor --n 200 --phases 4

Parts:

``rig``    random poses and targets, feasible prescriptions of each method; per prescription
           two directions within its envelope (hybrid: random; paper/secant: the predicted
           line, both ways) and two amplitudes (2 mm, 10 mm): the directional stiffness the
           mapper predicts through the command path, and what the simulated rig measures (the
           real driver, AK70-10 codec, virtual CAN bus, firmware twins and plant, in simulated
           time; ``mapper_sim_rig.py``).
``floor``  a workspace sample (poses >= 10 deg from the singular set, isotropic and anisotropic
           targets, hybrid gains within the motor's range): the worst-direction error at 2 mm
           and 10 mm of the first hybrid law ("before": t_ff = tau_target(q^) - Kp (q0 - q^)
           sent as is), of the control process's law now ("after"), and the quantisation floor,
           each the worst over several encoder phases (the sub-code position is unknown).
``envelope`` the same sample: how many hybrid prescriptions the old check (the total torque
           along the predicted path) passes that the envelope check rejects, and why.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mapper_sim_rig import measure_directional_k, prescription_of

from backend.stiffness import (
    HybridLaw,
    LimitKind,
    Method,
    command_path_accuracy,
    damping_from_stiffness,
    joint_stiffness,
    map_stiffness,
    stiffness_from_ellipse,
)
from backend.stiffness.command_path import (
    analytic_floor,
    directional_stiffness_at,
    directions,
    floor_law,
    static_law,
)
from backend.stiffness.wire import DEFAULT_GRID, vernier_friendly_kd
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import singularity_margin_rad

FloatArray = NDArray[np.float64]


def sample(n: int, seed: int) -> list[tuple[FloatArray, FloatArray]]:
    """n (q0, K) with hybrid gains inside the motor's range, poses >= 10 deg from singular."""
    rng = np.random.default_rng(seed)
    out: list[tuple[FloatArray, FloatArray]] = []
    while len(out) < n:
        q0 = rng.uniform(G.q_min_rad, G.q_max_rad)
        if float(singularity_margin_rad(q0)) < math.radians(10.0):
            continue
        if rng.random() < 0.5:
            k = np.eye(2) * rng.uniform(300.0, 3000.0)
        else:
            k = stiffness_from_ellipse(
                rng.uniform(1000.0, 3000.0), rng.uniform(300.0, 1000.0), rng.uniform(-1.5, 1.5)
            )
        kp = joint_stiffness(G, q0, k, np.array([0.0, 0.03]), Method.HYBRID).k_theta_nm_per_rad
        if np.all(np.isfinite(kp)) and np.all(kp <= 500.0):
            out.append((q0, k))
    return out


def stats(x: FloatArray) -> str:
    x = x[np.isfinite(x)]
    return (
        f"median {np.median(x):7.3f}  p95 {np.percentile(x, 95):7.3f}  max {np.max(x):8.3f}"
        f"  (n={x.size})"
    )


def part_rig(n: int, seed: int) -> None:
    print("== prediction vs simulated rig (directional stiffness, N/m) ==")
    rng = np.random.default_rng(seed + 1)
    rows = []
    t0 = time.perf_counter()
    for q0, k in sample(n, seed + 1):
        for method in (Method.HYBRID, Method.PAPER, Method.SECANT):
            try:
                mapped = map_stiffness(G, q0, k, [0.0, 0.03], method)
            except ValueError:
                continue
            if not mapped.feasible:
                continue  # the control process would refuse or fault it: nothing to measure
            kp, kd = mapped.k_theta_nm_per_rad, mapped.kd_nms_per_rad
            acc = command_path_accuracy(G, DEFAULT_GRID, method, k, q0, kp, kd, (0.002, 0.010))
            if method is Method.HYBRID:  # its envelope: every direction
                picks = [int(i) for i in rng.choice(48, size=2, replace=False)]
            else:  # paper/secant: their envelope is the predicted line (+Y here), both ways
                picks = [12, 36]
            for i in picks:
                u = directions(48)[i]
                try:
                    meas = measure_directional_k(
                        prescription_of(q0, k, kp, kd, method), u, (0.002, 0.010)
                    )
                except (RuntimeError, ValueError) as exc:
                    print(f"  skipped ({exc})")
                    continue
                angle = math.degrees(math.atan2(u[1], u[0]))
                for a, m in zip(acc.amplitudes, meas, strict=True):
                    des = float(a.k_designated_n_per_m[i])
                    pred = float(a.k_directional_n_per_m[i])
                    rows.append((method.value, a.amplitude_m, des, pred, m))
                    print(
                        f"  {method.value:6s} q0=({math.degrees(q0[0]):5.1f},"
                        f"{math.degrees(q0[1]):5.1f}) deg  u={angle:6.1f}"
                        f" deg  A={a.amplitude_m * 1e3:4.1f} mm  designated {des:8.2f}"
                        f"  predicted {pred:8.2f}  measured {m:8.2f}"
                        f"  (pred-meas)/meas {100 * (pred - m) / m:+7.3f} %"
                        f"  (meas-des)/des {100 * (m - des) / des:+7.3f} %"
                    )
    d = np.array([abs(r[3] - r[4]) / r[4] for r in rows])
    e = np.array([abs(r[4] - r[2]) / r[2] for r in rows])
    print(
        f"  {len(rows)} measurements in {time.perf_counter() - t0:.1f} s: |predicted - measured| / "
        f"measured: median {100 * np.median(d):.4f} %, max {100 * np.max(d):.4f} %; "
        f"|measured - designated| / designated: median {100 * np.median(e):.3f} %, "
        f"max {100 * np.max(e):.3f} %"
    )


def worst_over_phases(
    which: str,
    q0: FloatArray,
    k: FloatArray,
    kp: FloatArray,
    kd: FloatArray,
    a: float,
    phases: FloatArray,
) -> float:
    """The worst-direction error of a law ("before", "after", "floor") over encoder phases."""
    worst = 0.0
    for ph in phases:
        grid = DEFAULT_GRID.with_offsets((float(ph[0]), float(ph[1])))
        if which == "floor":
            law = floor_law(G, grid, k, q0)
        else:
            hl = HybridLaw.FEEDFORWARD if which == "before" else HybridLaw.COMPENSATED
            law = static_law(G, grid, Method.HYBRID, k, q0, kp, kd, hybrid_law=hl)
        worst = max(worst, float(directional_stiffness_at(G, law, q0, k, a).worst_error))
    return worst


def part_floor(n: int, seed: int, n_phases: int) -> None:
    print("== hybrid worst-direction error vs the quantisation floor (%) ==")
    rng = np.random.default_rng(seed + 2)
    phases = rng.uniform(0.0, DEFAULT_GRID.p_quantum_rad, (n_phases, 2))
    t0 = time.perf_counter()
    amps = (0.002, 0.010)
    res: dict[float, dict[str, list[float]]] = {
        a: {"before": [], "after": [], "floor": [], "analytic": []} for a in amps
    }
    for q0, k in sample(n, seed):
        kp = joint_stiffness(G, q0, k, np.array([0.0, 0.03]), Method.HYBRID).k_theta_nm_per_rad
        kd = vernier_friendly_kd(DEFAULT_GRID, damping_from_stiffness(kp))
        try:
            mapped = map_stiffness(G, q0, k, [0.0, 0.01], Method.HYBRID)
        except ValueError:
            continue
        if not mapped.feasible:
            continue  # an infeasible one saturates or trips a limit: no accuracy to speak of
        for a in amps:
            for name in ("before", "after", "floor"):
                res[a][name].append(worst_over_phases(name, q0, k, kp, kd, a, phases))
            res[a]["analytic"].append(analytic_floor(G, DEFAULT_GRID, k, q0, a))
    print(f"  ({time.perf_counter() - t0:.1f} s, {n_phases} encoder phases per prescription)")
    for a in amps:
        r = {key: np.array(v) for key, v in res[a].items()}
        print(f"  A = {a * 1e3:.0f} mm, {r['after'].size} feasible prescriptions:")
        print(f"    before (first law)     {stats(100 * r['before'])}")
        print(f"    after  (control law)   {stats(100 * r['after'])}")
        print(f"    floor                  {stats(100 * r['floor'])}")
        print(f"    floor, analytic bound  {stats(100 * r['analytic'])}")
        for name in ("before", "after"):
            ratio = r[name] / r["floor"]
            print(
                f"    {name:6s}/floor: median {np.median(ratio):.2f}  p95 "
                f"{np.percentile(ratio, 95):.2f}  max {np.max(ratio):.2f}  within 1.5x: "
                f"{100 * np.mean(ratio <= 1.5):.1f} %"
            )


def part_envelope(n: int, seed: int) -> None:
    print("== hybrid feasibility: the old check vs the envelope check ==")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed + 3)
    old_ok = new_ok = 0
    reasons: dict[str, int] = {}
    for q0, k in sample(n, seed):
        a = rng.uniform(0.0, 2 * math.pi)
        d = 0.03 * np.array([math.cos(a), math.sin(a)])
        try:
            r = map_stiffness(G, q0, k, d, Method.HYBRID)
        except ValueError:
            continue
        envelope_kinds = {v.limit for v in r.violations if "for a push of up to" in v.message}
        other = [v for v in r.violations if "for a push of up to" not in v.message]
        if not other:
            old_ok += 1
            if envelope_kinds:
                for kind in envelope_kinds:
                    reasons[kind.value] = reasons.get(kind.value, 0) + 1
        new_ok += int(r.feasible)
    print(
        f"  {n} hybrid prescriptions (30 mm, random direction), {time.perf_counter() - t0:.1f} s:"
        f" old check feasible {old_ok}, envelope check feasible {new_ok}; rejected by the "
        f"envelope only: {old_ok - new_ok} ({100 * (old_ok - new_ok) / max(old_ok, 1):.1f} % of "
        f"the old-feasible), by limit: {reasons}"
    )
    print(f"  (feed-forward over its limit: {reasons.get(LimitKind.FEEDFORWARD_TORQUE.value, 0)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--part", choices=("rig", "floor", "envelope", "all"), default="all")
    ap.add_argument("--n", type=int, default=120, help="workspace sample size (floor, envelope)")
    ap.add_argument("--rig-n", type=int, default=4, help="prescriptions measured on the rig")
    ap.add_argument("--phases", type=int, default=3, help="encoder phases per prescription")
    ap.add_argument("--seed", type=int, default=18)
    args = ap.parse_args()
    if args.part in ("rig", "all"):
        part_rig(args.rig_n, args.seed)
    if args.part in ("floor", "all"):
        part_floor(args.n, args.seed, args.phases)
    if args.part in ("envelope", "all"):
        part_envelope(args.n, args.seed)


if __name__ == "__main__":
    main()
