"""The validation report's figures as PNG files (layer: backend validation, plots).

- Figs. 9-12 (:func:`draw_force_displacement`): force the rig applies against the carriage
  displacement (the pin holds the endpoint on the carriage; the axis says "carriage", as the
  report's text does), one colour per designated stiffness, out (solid) and back (dashed) branches
  averaged over the cycles, the mapper's exact-kinematics prediction as a thin dotted line.
- Figs. 13-14 (:func:`draw_designated_vs_experimental`): experimental against designated
  stiffness per pose for one axis, + side filled, − side hollow, the quadratic fit of the
  + side and the identity line.
- :func:`draw_worst_error_maps`: the worst directional stiffness error of each method over the
  workspace (``WorkspaceMap.worst_error``), one row per axis, one column per method.

Figs. 2-5 are :func:`backend.plots.maps.draw_ratio_map`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from backend.stiffness import Axis, WorkspaceMap
from backend.validation.analysis import fit_quadratic
from backend.validation.runner import TestResult

__all__ = [
    "FORCE_FIGURE",
    "STIFFNESS_FIGURE",
    "draw_designated_vs_experimental",
    "draw_force_displacement",
    "draw_worst_error_maps",
]

#: The paper's figure number of each (pose index, axis) force plot, and of each axis' Fig. 13/14.
FORCE_FIGURE = {(0, Axis.Y): 9, (0, Axis.X): 10, (1, Axis.Y): 11, (1, Axis.X): 12}
STIFFNESS_FIGURE = {Axis.Y: 13, Axis.X: 14}

_DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_force_displacement(tests: Sequence[TestResult], title: str, path: Path) -> Path:
    """Force vs displacement for the tests of one pose and axis (complete ones). Returns path."""
    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=_DPI)
    done = [t for t in tests if t.analysis is not None]
    cmap = plt.get_cmap("viridis")
    ks = [t.spec.k_n_per_m for t in done]
    norm = Normalize(min(ks, default=0.0), max(ks, default=1.0) * 1.15)
    for t in done:
        a = t.analysis
        if a is None:  # `done` holds analysed tests only
            raise RuntimeError(f"test {t.spec.test_id} has no analysis")
        colour = cmap(norm(t.spec.k_n_per_m))
        s_mm = a.s_m * 1e3
        for values, style in ((a.force_out_n, "-"), (a.force_back_n, "--")):
            ok = np.isfinite(values)
            ax.plot(s_mm[ok], values[ok], style, color=colour, marker=".", ms=4, lw=1.2)
        prof = t.mapping["profile"]
        ax.plot(
            np.asarray(prof["s_m"]) * 1e3,
            np.asarray(prof["force_along_n"], dtype=float),
            ":",
            color="0.35",
            lw=0.9,
        )
        ax.plot([], [], "-", color=colour, label=f"{t.spec.k_n_per_m:g} N/m")
    ax.plot([], [], "k-", label="out (loading)")
    ax.plot([], [], "k--", label="back")
    ax.plot([], [], ":", color="0.35", label="mapper prediction")
    ax.axhline(0.0, color="0.8", lw=0.6)
    ax.axvline(0.0, color="0.8", lw=0.6)
    ax.set_xlabel("carriage displacement along the axis (mm)")
    ax.set_ylabel("force the rig applies along the axis (N)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="upper left")
    return _save(fig, path)


def draw_designated_vs_experimental(
    by_pose: Sequence[tuple[str, Sequence[TestResult]]], title: str, path: Path
) -> Path:
    """Experimental against designated stiffness for one axis, one series per pose."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=_DPI)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    k_all: list[float] = []
    for (label, tests), colour in zip(by_pose, colours, strict=False):
        done = [t for t in tests if t.analysis is not None]
        if not done:
            continue
        k = np.array([t.spec.k_n_per_m for t in done])
        plus = np.array([t.analysis.plus.slope for t in done if t.analysis is not None])
        minus = np.array([t.analysis.minus.slope for t in done if t.analysis is not None])
        k_all.extend(k)
        ax.plot(k, plus, "o", color=colour, label=f"{label}, + side")
        ax.plot(k, minus, "o", mfc="none", color=colour, label=f"{label}, − side")
        quad = fit_quadratic(k, plus)
        if math.isfinite(quad.coefficients[0]):
            xs = np.linspace(0.0, k.max() * 1.05, 100)
            a, b, c = quad.coefficients
            ax.plot(
                xs,
                quad(xs),
                "-",
                color=colour,
                lw=1,
                label=f"fit: {a:.3g} k² + {b:.3f} k + {c:.3g} (R² {quad.r2:.4f})",
            )
    top = max(k_all, default=1.0) * 1.1
    ax.plot([0, top], [0, top], color="0.6", lw=0.8, ls="--", label="experimental = designated")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("designated stiffness (N/m)")
    ax.set_ylabel("experimental stiffness, slope of the linear fit (N/m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def draw_worst_error_maps(
    maps: Sequence[Sequence[WorkspaceMap]],
    poses_rad: Sequence[tuple[float, float]],
    path: Path,
    *,
    vmin: float = 1e-3,
    vmax: float = 3.0,
) -> Path:
    """Heat maps of the worst directional stiffness error, rows = axes, columns = methods.

    Logarithmic colours from ``vmin`` (0.1 %; exact zeros, ``hybrid``, are drawn at it) to
    ``vmax`` (300 %); white is unreachable or singular; the test poses are marked with crosses.
    """
    rows, cols = len(maps), len(maps[0])
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.3 * cols, 3.7 * rows), dpi=_DPI, squeeze=False, sharex=True
    )
    mesh = None
    for r, row in enumerate(maps):
        for c, m in enumerate(row):
            ax = axes[r][c]
            t1, t2 = np.degrees(m.theta1_rad), np.degrees(m.theta2_rad)
            err = np.where(m.singular, np.nan, m.worst_error)
            mesh = ax.pcolormesh(
                t2,
                t1,
                np.maximum(err, vmin),
                shading="auto",
                cmap="magma_r",
                norm=LogNorm(vmin=vmin, vmax=vmax, clip=True),
            )
            if m.infeasible.any():
                border = m.infeasible.astype(float)
                ax.contour(t2, t1, border, levels=[0.5], colors="c", linewidths=0.8)
            for q in poses_rad:
                ax.plot(math.degrees(q[1]), math.degrees(q[0]), "x", color="lime", ms=8, mew=2)
            finite = err[np.isfinite(err)]
            median = float(np.median(finite)) if finite.size else math.nan
            below = float(np.mean(finite < 0.1)) if finite.size else math.nan
            ax.set_title(
                f"{m.method.value}, gains for {m.displacement_m * 1e3:.0f} mm along "
                f"{m.axis.value.upper()}\nmedian {median * 100:.1f} %, "
                f"{below * 100:.0f} % of poses below 10 %",
                fontsize=9,
            )
            if r == rows - 1:
                ax.set_xlabel("θ2 (deg)")
            if c == 0:
                ax.set_ylabel("θ1 (deg)")
    if mesh is not None:
        cbar = fig.colorbar(mesh, ax=axes, extend="both", shrink=0.8)
        cbar.set_label("worst directional stiffness error  max_u |uᵀK_ach u / uᵀK u − 1|")
        cbar.set_ticks([1e-3, 1e-2, 1e-1, 1.0])
        cbar.set_ticklabels(["≤ 0.1 %", "1 %", "10 %", "100 %"])
    fig.suptitle(
        "Worst directional stiffness error at q0 over the workspace, isotropic K "
        "(hybrid: 0 with its feed-forward)\ncyan line: border of the infeasible region; "
        "white: singular or unreachable; x: the test poses",
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
