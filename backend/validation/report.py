"""The validation report: one self-contained HTML file plus its PNG figures
(layer: backend validation, report).

:func:`write_report` reads a run folder (``backend.validation.store``) and writes
``RUN_DIR/report/index.html`` (the figures embedded as base64 PNG, no external assets) and the
PNG files next to it:

- the run's metadata: protocol, rig and plant parameters, software version, dates, times;
- a table like the paper's Table I with the results: + / − slopes and R², hysteresis, the
  mapper's exact-kinematics prediction of both slopes, and each method's criterion
  (:func:`criterion`): ``paper`` and ``secant`` + side within 2 % of the mapper's exact
  prediction (the exact closed form itself is +4.6 % at (30°, 30°) along Y, so "within 2 % of
  designated" cannot hold for them), ``hybrid`` + side within 2 % of designated,
  ``compensated`` both sides within 3 % of designated;
- the quadratic fits of Figs. 13-14 with the curvature tested only against a stated noise
  model (the F/T sensor's), none for a deterministic run;
- a note on Fig. 5 (its blow-up lies at θ1 ≈ 0; the paper's text says θ2);
- with ``compare=``, the same tests under other methods (e.g. paper / secant / hybrid /
  compensated on the non-ideal rig) side by side;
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.plots.maps import PAPER_FIGURE, draw_ratio_map
from backend.stiffness import Axis, Method, grid_over_limits, workspace_map
from backend.validation.analysis import (
    curvature_against_noise,
    fit_quadratic,
    slope_noise_n_per_m,
)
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

__all__ = ["Criterion", "criterion", "write_report"]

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
    """A number for a cell: "–" when missing, and never a negative zero ("-0.00")."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    text = format(x, fmt)
    if text.startswith("-") and not any(ch in "123456789" for ch in text.split("e")[0]):
        text = text[1:]
    return text


@dataclass(frozen=True, slots=True)
class Criterion:
    """A test's acceptance criterion and whether it holds.

    Attributes:
        text: what is compared, for the table.
        passed: whether it holds (None: the test has no result).
    """

    text: str
    passed: bool | None


#: Tolerances of the criteria (relative).
PAPER_TOLERANCE = 0.02
COMPENSATED_TOLERANCE = 0.03


def criterion(t: TestResult) -> Criterion:
    """The test's criterion per method (module docstring)."""
    method = str(t.mapping.get("method", ""))
    a = t.analysis
    k = t.spec.k_n_per_m
    if method in (Method.PAPER.value, Method.SECANT.value):
        ref = t.mapping.get("profile", {}).get("k_plus_n_per_m")
        text = "+ within 2 % of the exact prediction"
        if a is None or ref is None:
            return Criterion(text, None)
        return Criterion(text, abs(a.plus.slope / float(ref) - 1.0) <= PAPER_TOLERANCE)
    if method == Method.HYBRID.value:
        text = "+ within 2 % of designated"
        if a is None:
            return Criterion(text, None)
        return Criterion(text, abs(a.plus.slope / k - 1.0) <= PAPER_TOLERANCE)
    text = "± within 3 % of designated"
    if a is None:
        return Criterion(text, None)
    worst = max(abs(a.plus.slope / k - 1.0), abs(a.minus.slope / k - 1.0))
    return Criterion(text, worst <= COMPENSATED_TOLERANCE)


def _verdict(c: Criterion) -> str:
    return "–" if c.passed is None else ("yes" if c.passed else "no")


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
        "<th>R² −</th><th>predicted −<br>(N/m)</th><th>− / designated</th>"
        "<th>hysteresis<br>(mJ)</th>"
        "<th class=l>criterion</th><th>met</th><th class=l>status</th></tr>"
    )
    rows = []
    for t in tests:
        a = t.analysis
        prof = t.mapping.get("profile", {})
        kt = t.mapping.get("k_theta_nm_per_rad", [math.nan, math.nan])
        k = t.spec.k_n_per_m
        ratio = a.plus.slope / k if a is not None else math.nan
        ratio_minus = a.minus.slope / k if a is not None else math.nan
        crit = criterion(t)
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
            f"<td>{_f(prof.get('k_minus_n_per_m'))}</td><td>{_f(ratio_minus, '.3f')}</td>"
            f"<td>{_f(a.hysteresis_j * 1e3 if a else None, '.2f')}</td>"
            f"<td class=l>{html.escape(crit.text)}</td><td>{_verdict(crit)}</td>"
            f"<td class=l>{html.escape(status[:300])}</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def _slope_sigma(protocol: ValidationProtocol, t: TestResult) -> float:
    a = t.analysis
    if a is None:
        return math.nan
    plus = t.stop_s_m >= -1e-12
    pts = np.unique(np.round(t.stop_s_m[plus], 9))
    pts = np.concatenate((pts, pts))  # out and back points at each position
    return slope_noise_n_per_m(
        pts,
        t.stop_force_std_n[plus],
        samples_per_stop=max(1, round(protocol.sample_s / protocol.control_period_s)),
        cycles=protocol.cycles,
    )


def _noiseless(meta: dict[str, Any]) -> bool:
    """A simulated rig whose sensor has no noise: every run of it gives the same numbers."""
    rig = meta.get("rig") or {}
    if rig.get("kind") != "simulated":
        return False
    noise = rig.get("config", {}).get("sensor", {}).get("force_noise_std_n", [1.0])
    return all(float(v) == 0.0 for v in noise)


def _fit_table(
    protocol: ValidationProtocol, tests: Sequence[TestResult], *, deterministic: bool
) -> str:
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
            sigma = np.array([_slope_sigma(protocol, t) for t in sel])
            noise = curvature_against_noise(
                k, plus, np.zeros_like(sigma) if deterministic else sigma
            )
            if noise.deterministic:
                against = "deterministic run: no noise to test against"
            else:
                against = (
                    f"a = {_f(noise.a, '.3e')} ± {_f(noise.a_stderr, '.1e')} "
                    f"(t = {_f(noise.t, '.0f')}; slope noise {_f(float(np.nanmax(sigma)), '.2f')}"
                    " N/m)"
                )
            rows.append(
                f"<tr><td class=l>{sel[0].spec.pose_label}</td><td>{axis.value.upper()}</td>"
                f"<td>{_f(a, '.3e')}</td><td>{_f(b, '.4f')}</td>"
                f"<td>{_f(c, '.1f')}</td>"
                f"<td>{_f(quad.curvature_share(float(k.max())) * 100, '.1f')} %</td>"
                f"<td>{_f(quad.r2, '.5f')}</td><td class=l>{html.escape(against)}</td></tr>"
            )
    head = (
        "<tr><th class=l>pose</th><th>axis</th><th>a (m/N)</th><th>b</th><th>c (N/m)</th>"
        "<th>|a|k²/k_exp at k max</th><th>R²</th>"
        "<th class=l>curvature against the sensor-noise model</th></tr>"
    )
    return f"<table>{head}{''.join(rows)}</table>"


_NOISE_NOTE = (
    "<p class=note>No significance statistic is computed from the fit's own residuals: on a "
    "simulated rig they are the model's higher-order curvature, not noise, and a t value of "
    "them would measure nothing. The curvature is tested only against a stated noise model: "
    "the F/T sensor's scatter within each stop's averaging window, taken as independent "
    "Gaussian noise on every sample and propagated into each slope (weighted least squares); "
    "a run without sensor noise is deterministic and gets no test. The curvature share "
    "|a|k²/k_exp says how large the quadratic term is, which is what matters.</p>"
)

_FIG5_NOTE = (
    "<p class=note><b>Fig. 5 and the paper's text.</b> Along Y the joint motion of a pure "
    "endpoint move is Δθ = J⁻¹(0, Δy): Δθ2 = −l1 sin θ1 Δy / det J, which vanishes at "
    "θ1 = 0, so k_θ2 = K_q22 + (Δθ1/Δθ2) K_q21 blows up along θ1 ≈ 0, and our Fig. 5 shows it "
    "there. The paper's text says Fig. 5's ratio \"notably increases when the joint angle θ2 "
    'approaches zero" (and its caption says the endpoint moves along x). The math supports '
    "the code; the paper's statement holds for Fig. 2 (along X, Δθ1 = −l2 sin θ2 Δx / det J "
    "vanishes at θ2 = 0), not for Fig. 5.</p>"
)


def _map_figures(
    geometry: ArmGeometry, protocol: ValidationProtocol, out: Path, step_deg: float
) -> tuple[list[Path], Path]:
    t1, t2 = grid_over_limits(geometry, math.radians(step_deg))
    k = 1000.0  # the ratios do not depend on the magnitude
    d = abs(protocol.predicted_displacement_m)
    ratio_paths = []
    # compensated: its link-side gains are hybrid's (the transmission changes only the motor's)
    ratio_method = protocol.method if isinstance(protocol.method, Method) else Method.HYBRID
    for axis in (Axis.X, Axis.Y):
        m = workspace_map(
            geometry,
            ratio_method,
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


def _key(t: TestResult) -> tuple[float, float, str, float]:
    return (
        round(t.spec.q0_rad[0], 9),
        round(t.spec.q0_rad[1], 9),
        t.spec.axis.value,
        t.spec.k_n_per_m,
    )


def _comparison(runs: Sequence[tuple[str, dict[str, Any], list[TestResult]]]) -> str:
    """The same tests under each run's method: slope / designated on both sides, criterion."""
    header = "".join(
        f"<th colspan=3>{html.escape(label)}<br><small>"
        f"{html.escape(str(meta['protocol']['method']))} on "
        f"{html.escape(str(meta.get('rig', {}).get('description', '?')))}</small></th>"
        for label, meta, _ in runs
    )
    sub = "<th>+ / k</th><th>− / k</th><th>met</th>" * len(runs)
    by_run = [{_key(t): t for t in tests} for _, _, tests in runs]
    keys = sorted({k for d in by_run for k in d}, key=lambda k: (k[0], k[1], k[2], k[3]))
    rows = []
    for key in keys:
        first = next(d[key] for d in by_run if key in d)
        cells = []
        for d in by_run:
            t = d.get(key)
            if t is None:
                cells.append("<td>–</td><td>–</td><td>–</td>")
                continue
            a, k = t.analysis, t.spec.k_n_per_m
            if a is None:
                reason = html.escape(f"{t.status.value}: {t.message}"[:200])
                cells.append(f"<td colspan=3 class=l><small>{reason}</small></td>")
                continue
            cells.append(
                f"<td>{_f(a.plus.slope / k, '.3f')}</td><td>{_f(a.minus.slope / k, '.3f')}</td>"
                f"<td>{_verdict(criterion(t))}</td>"
            )
        rows.append(
            f"<tr><td class=l>{first.spec.pose_label}</td><td>{first.spec.axis.value.upper()}</td>"
            f"<td>{first.spec.k_n_per_m:g}</td>{''.join(cells)}</tr>"
        )
    head = (
        f"<tr><th class=l rowspan=2>pose</th><th rowspan=2>axis</th><th rowspan=2>k (N/m)</th>"
        f"{header}</tr><tr>{sub}</tr>"
    )
    return f"<table>{head}{''.join(rows)}</table>"


def _transmission_section(tests: Sequence[TestResult]) -> list[str]:
    """The identified transmission a compensated run used (empty for other methods)."""
    used = next((t.mapping["transmission"] for t in tests if "transmission" in t.mapping), None)
    if used is None:
        return []
    rows = "".join(
        f"<tr><td>{i + 1}</td><td>{_f(j['compliance_rad_per_nm'] * 1e3, '.4f')}</td>"
        f"<td>{_f(1.0 / j['compliance_rad_per_nm'] if j['compliance_rad_per_nm'] else None)}</td>"
        f"<td>{_f(j['backlash_rad'] * 1e3, '.2f')}</td><td>{_f(j['coulomb_nm'], '.3f')}</td>"
        f"<td>{_f(j['viscous_nm_s_per_rad'], '.3f')}</td></tr>"
        for i, j in enumerate(used)
    )
    return [
        "<h2>Identified transmission (compensated method)</h2>",
        "<table><tr><th>joint</th><th>compliance (mrad/(N·m))</th><th>stiffness (N·m/rad)</th>"
        "<th>backlash (mrad)</th><th>Coulomb (N·m)</th><th>viscous (N·m·s/rad)</th></tr>"
        f"{rows}</table>",
        "<p class=note>Identified on the rig from the carriage, the F/T sensor and the motors' "
        "replies (backend.validation.identification); the compliance includes the rig's pin "
        "bearing. The k_θ column of the results table shows the motor-side Kp the compensation "
        "commands.</p>",
    ]


def write_report(
    run_dir: Path,
    *,
    out_dir: Path | None = None,
    map_step_deg: float = 1.0,
    compare: Sequence[Path] = (),
) -> Path:
    """Write the report of the run in ``run_dir``; returns the HTML file's path.

    Args:
        run_dir: a run folder.
        out_dir: where to write (default ``run_dir / "report"``).
        map_step_deg: grid step of the workspace maps, degrees.
        compare: other run folders (the same tests under other methods) for the comparison
            section.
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
    comparison: list[str] = []
    if compare:
        runs = [(run_dir.name, meta, tests)]
        runs += [(p.name, *load_run(p)) for p in compare]
        comparison = [
            "<h2>Methods compared on the same rig</h2>",
            _comparison(runs),
            "<p class=note>Experimental slope over designated stiffness on each side, and "
            "whether the method's criterion holds (paper, secant: + within 2 % of the mapper's "
            "exact prediction; hybrid: + within 2 % of designated; compensated: both sides "
            "within 3 % of designated). On the non-ideal rig the uncompensated methods lose "
            "the transmission's series compliance (falling with k); compensated renders the "
            "hybrid law through the identified transmission.</p>",
        ]
    body = [
        f"<h1>Stiffness validation: {html.escape(protocol.name)}</h1>",
        f"<p>Run folder <code>{html.escape(str(run_dir))}</code>, created {meta.get('created')}"
        f", status <b>{meta.get('status')}</b>, {len(tests)} of {len(protocol.tests())} tests "
        "recorded. Forces are those the rig applies to hold the endpoint (positive slope = "
        "stiffness); displacements are the carriage displacement along the tested axis, from "
        "the reference pose (the pin holds the endpoint on the carriage).</p>",
        "<h2>Results (Table I)</h2>",
        _results_table(tests),
        "<p class=note>predicted ±: slopes of a linear fit of the mapper's exact-kinematics force "
        "profile over the same stops (what a rigid, ideal arm with these gains gives). "
        "Hysteresis: area between the out and back branches, both sides. Criterion per "
        "method: paper and secant, + side within 2 % of the mapper's exact prediction (the "
        "exact closed form itself gives +4.6 % at (30°, 30°) along Y, so within 2 % of "
        "designated cannot hold there); hybrid, + side within 2 % of designated; compensated, "
        "both sides within 3 % of designated.</p>",
        *_transmission_section(tests),
        *comparison,
        "<h2>Designated vs experimental (+ side), quadratic fits</h2>",
        _fit_table(protocol, tests, deterministic=_noiseless(meta)),
        _NOISE_NOTE,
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
        _FIG5_NOTE,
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
