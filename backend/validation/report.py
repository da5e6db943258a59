"""The validation report: one self-contained HTML file plus its PNG figures
(layer: backend validation, report).

:func:`write_report` reads a run folder (``backend.validation.store``) and writes
``RUN_DIR/report/index.html`` (the figures embedded as base64 PNG, no external assets) and the
PNG files next to it:

- the run's metadata: protocol, rig and plant parameters, software version, dates, times;
- a table like the paper's Table I with the results: + / − slopes and R², hysteresis, and the
  mapper's exact-kinematics prediction of both slopes;
- Figs. 9-12 (force against displacement per stiffness), 13-14 (experimental against
  designated stiffness, quadratic fits), 2-5 (joint-stiffness ratio maps for the run's method,
  ``backend.plots.maps``), and the workspace comparison of ``paper``, ``secant`` and
  ``hybrid``: the worst directional stiffness error as heat maps.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from backend.plots.maps import PAPER_FIGURE, draw_ratio_map
from backend.stiffness import Axis, Method, grid_over_limits, workspace_map
from backend.validation.analysis import fit_quadratic
from backend.validation.figures import (
    FORCE_FIGURE,
    STIFFNESS_FIGURE,
    draw_designated_vs_experimental,
    draw_force_displacement,
    draw_worst_error_maps,
)
from backend.validation.protocol import ValidationProtocol
from backend.validation.runner import TestResult, load_run
from hardware.arm import ArmGeometry

__all__ = ["write_report"]

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; font-size: 0.85em; margin: 1em 0; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
tr.bad td { background: #fde8e8; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
.figs { display: grid; grid-template-columns: 1fr 1fr; gap: 1em; }
pre { background: #f7f7f7; padding: 0.8em; font-size: 0.8em; overflow-x: auto; }
.note { color: #555; font-size: 0.9em; }
"""


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _f(x: Any, fmt: str = ".0f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return format(x, fmt)


def _pose_index(protocol: ValidationProtocol, q: tuple[float, float]) -> int:
    for i, p in enumerate(protocol.poses_rad):
        if abs(p[0] - q[0]) < 1e-9 and abs(p[1] - q[1]) < 1e-9:
            return i
    return -1


def _results_table(tests: Sequence[TestResult]) -> str:
    head = (
        "<tr><th>Test</th><th class=l>pose</th><th>axis</th><th>k designated<br>(N/m)</th>"
        "<th>k_θ1, k_θ2<br>(N·m/rad)</th><th>+ slope<br>(N/m)</th><th>R² +</th>"
        "<th>predicted +<br>(N/m)</th><th>+ / designated</th><th>− slope<br>(N/m)</th>"
        "<th>R² −</th><th>predicted −<br>(N/m)</th><th>hysteresis<br>(mJ)</th>"
        "<th class=l>status</th></tr>"
    )
    rows = []
    for t in tests:
        a = t.analysis
        prof = t.mapping.get("profile", {})
        kt = t.mapping.get("k_theta_nm_per_rad", [math.nan, math.nan])
        k = t.spec.k_n_per_m
        ratio = a.plus.slope / k if a is not None else math.nan
        status = t.status.value + (f": {t.message}" if t.message else "")
        cls = "" if t.status.value == "complete" else " class=bad"
        rows.append(
            f"<tr{cls}><td title='{t.spec.test_id}'>{t.spec.number}<br><small>{t.spec.test_id}"
            f"</small></td><td class=l>{t.spec.pose_label}</td>"
            f"<td>{t.spec.axis.value.upper()}</td><td>{k:g}</td>"
            f"<td>{_f(kt[0], '.1f')}, {_f(kt[1], '.1f')}</td>"
            f"<td>{_f(a.plus.slope if a else None)}</td>"
            f"<td>{_f(a.plus.r2 if a else None, '.4f')}</td>"
            f"<td>{_f(prof.get('k_plus_n_per_m'))}</td><td>{_f(ratio, '.3f')}</td>"
            f"<td>{_f(a.minus.slope if a else None)}</td>"
            f"<td>{_f(a.minus.r2 if a else None, '.4f')}</td>"
            f"<td>{_f(prof.get('k_minus_n_per_m'))}</td>"
            f"<td>{_f(a.hysteresis_j * 1e3 if a else None, '.2f')}</td>"
            f"<td class=l>{html.escape(status[:160])}</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def _fit_table(protocol: ValidationProtocol, tests: Sequence[TestResult]) -> str:
    rows = []
    for axis in protocol.axes:
        for i, _q in enumerate(protocol.poses_rad):
            sel = [
                t
                for t in tests
                if t.spec.axis is axis and _pose_index(protocol, t.spec.q0_rad) == i and t.analysis
            ]
            if not sel:
                continue
            k = np.array([t.spec.k_n_per_m for t in sel])
            plus = np.array([t.analysis.plus.slope for t in sel if t.analysis])
            quad = fit_quadratic(k, plus)
            a, b, c = quad.coefficients
            rows.append(
                f"<tr><td class=l>{sel[0].spec.pose_label}</td><td>{axis.value.upper()}</td>"
                f"<td>{_f(a, '.3e')} ± {_f(quad.stderr[0], '.1e')}</td><td>{_f(b, '.4f')}</td>"
                f"<td>{_f(c, '.1f')}</td><td>{_f(quad.t_quadratic, '.1f')}</td>"
                f"<td>{_f(quad.curvature_share(float(k.max())) * 100, '.1f')} %</td>"
                f"<td>{_f(quad.r2, '.5f')}</td></tr>"
            )
    head = (
        "<tr><th class=l>pose</th><th>axis</th><th>a (m/N)</th><th>b</th><th>c (N/m)</th>"
        "<th>t of a</th><th>|a|k²/k_exp at k max</th><th>R²</th></tr>"
    )
    return f"<table>{head}{''.join(rows)}</table>"


def _map_figures(
    geometry: ArmGeometry, protocol: ValidationProtocol, out: Path, step_deg: float
) -> tuple[list[Path], Path]:
    t1, t2 = grid_over_limits(geometry, math.radians(step_deg))
    k = 1000.0  # the ratios do not depend on the magnitude
    d = abs(protocol.predicted_displacement_m)
    ratio_paths = []
    for axis in (Axis.X, Axis.Y):
        m = workspace_map(
            geometry,
            protocol.method,
            kx_n_per_m=k,
            ky_n_per_m=k,
            axis=axis,
            displacement_m=d,
            theta1_rad=t1,
            theta2_rad=t2,
        )
        for joint in (0, 1):
            fig = PAPER_FIGURE[(axis, joint)]
            ratio_paths.append(draw_ratio_map(m, joint, out / f"fig{fig:02d}_ratio.png"))
    maps = [
        [
            workspace_map(
                geometry,
                method,
                kx_n_per_m=k,
                ky_n_per_m=k,
                axis=axis,
                displacement_m=d,
                theta1_rad=t1,
                theta2_rad=t2,
            )
            for method in (Method.PAPER, Method.SECANT, Method.HYBRID)
        ]
        for axis in (Axis.X, Axis.Y)
    ]
    worst = draw_worst_error_maps(maps, protocol.poses_rad, out / "workspace_worst_error.png")
    return sorted(ratio_paths), worst


def _geometry(data: dict[str, Any]) -> ArmGeometry:
    g = data
    return ArmGeometry(
        l1_m=float(g["l1_m"]),
        l2_m=float(g["l2_m"]),
        fourbar_offset_rad=float(g["fourbar_offset_rad"]),
        q_min_rad=(float(g["q_min_rad"][0]), float(g["q_min_rad"][1])),
        q_max_rad=(float(g["q_max_rad"][0]), float(g["q_max_rad"][1])),
        input_link_m=float(g["input_link_m"]),
    )


def write_report(run_dir: Path, *, out_dir: Path | None = None, map_step_deg: float = 1.0) -> Path:
    """Write the report of the run in ``run_dir``; returns the HTML file's path.

    Args:
        run_dir: a run folder.
        out_dir: where to write (default ``run_dir / "report"``).
        map_step_deg: grid step of the workspace maps, degrees.
    """
    meta, tests = load_run(run_dir)
    protocol = ValidationProtocol.from_json(meta["protocol"])
    geometry = _geometry(meta["geometry"])
    out = out_dir or run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    force_figs: list[tuple[int, Path]] = []
    for i, _q in enumerate(protocol.poses_rad):
        for axis in protocol.axes:
            sel = [
                t
                for t in tests
                if t.spec.axis is axis and _pose_index(protocol, t.spec.q0_rad) == i
            ]
            if not sel:
                continue
            fig = FORCE_FIGURE.get((i, axis), 90 + len(force_figs))
            title = (
                f"Fig. {fig}: force along {axis.value.upper()} vs displacement at "
                f"{sel[0].spec.pose_label}\n{protocol.method.value} gains mapped for "
                f"{protocol.predicted_displacement_m * 1e3:+.0f} mm, averaged over "
                f"{protocol.cycles} cycle(s)"
            )
            path = draw_force_displacement(sel, title, out / f"fig{fig:02d}_force.png")
            force_figs.append((fig, path))
    stiff_figs: list[tuple[int, Path]] = []
    for axis in protocol.axes:
        by_pose = []
        for i, _q in enumerate(protocol.poses_rad):
            sel = [
                t
                for t in tests
                if t.spec.axis is axis and _pose_index(protocol, t.spec.q0_rad) == i
            ]
            if sel:
                by_pose.append((sel[0].spec.pose_label, sel))
        fig = STIFFNESS_FIGURE[axis]
        title = f"Fig. {fig}: experimental vs designated stiffness along {axis.value.upper()}"
        path = draw_designated_vs_experimental(by_pose, title, out / f"fig{fig:02d}_stiffness.png")
        stiff_figs.append((fig, path))
    ratio_paths, worst_path = _map_figures(geometry, protocol, out, map_step_deg)
    timing = {k: meta.get(k) for k in ("software", "calls", "resumed")}
    body = [
        f"<h1>Stiffness validation: {html.escape(protocol.name)}</h1>",
        f"<p>Run folder <code>{html.escape(str(run_dir))}</code>, created {meta.get('created')}"
        f", status <b>{meta.get('status')}</b>, {len(tests)} of {len(protocol.tests())} tests "
        "recorded. Forces are those the rig applies to hold the endpoint (positive slope = "
        "stiffness); displacements are the carriage's, from the reference pose.</p>",
        "<h2>Results (Table I)</h2>",
        _results_table(tests),
        "<p class=note>predicted ±: slopes of a linear fit of the mapper's exact-kinematics force "
        "profile over the same stops (what a rigid, ideal arm with these gains gives). "
        "Hysteresis: area between the out and back branches, both sides.</p>",
        "<h2>Designated vs experimental (+ side), quadratic fits</h2>",
        _fit_table(protocol, tests),
        '<div class="figs">',
        *(_img(p, f"Fig. {n}") for n, p in sorted(stiff_figs)),
        "</div>",
        "<h2>Force against displacement (Figs. 9-12)</h2>",
        '<div class="figs">',
        *(_img(p, f"Fig. {n}") for n, p in sorted(force_figs)),
        "</div>",
        "<h2>Workspace comparison: paper, secant, hybrid</h2>",
        _img(worst_path, "worst directional error maps"),
        f"<h2>Joint-stiffness ratio maps, {protocol.method.value} (Figs. 2-5)</h2>",
        '<div class="figs">',
        *(_img(p, p.stem) for p in ratio_paths),
        "</div>",
        "<h2>Metadata</h2>",
        "<h3>Protocol</h3>",
        f"<pre>{html.escape(json.dumps(meta['protocol'], indent=1))}</pre>",
        "<h3>Rig (simulator: plant, sensor)</h3>",
        f"<pre>{html.escape(json.dumps(meta.get('rig'), indent=1))}</pre>",
        "<h3>Arm geometry</h3>",
        f"<pre>{html.escape(json.dumps(meta.get('geometry'), indent=1))}</pre>",
        "<h3>Software and timing</h3>",
        f"<pre>{html.escape(json.dumps(timing, indent=1))}</pre>",
    ]
    page = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>Stiffness validation {html.escape(protocol.name)}</title>"
        f"<style>{_CSS}</style></head><body>{''.join(body)}</body></html>"
    )
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index
