"""The paper's Figs. 2-5: joint-stiffness ratio maps as PNG files (layer: backend plots)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt
import numpy as np

from backend.stiffness import Axis, WorkspaceMap

#: Which paper figure each (axis, joint) pair is.
PAPER_FIGURE = {(Axis.X, 0): 2, (Axis.X, 1): 3, (Axis.Y, 0): 4, (Axis.Y, 1): 5}


def draw_ratio_map(m: WorkspaceMap, joint: int, path: Path) -> Path:
    """Draw k_theta_joint / k_axis over the grid (degrees on the axes) with the singular band
    hatched and the infeasible region outlined. ``joint`` is 0 or 1. Returns ``path``.

    The colour range is the 2nd-98th percentile of the finite values, so the blow-up where a
    joint barely moves (the paper's observation near theta2 = 0) does not flatten the rest;
    values beyond it saturate (the colour bar's arrows).
    """
    t1_deg = np.degrees(m.theta1_rad)
    t2_deg = np.degrees(m.theta2_rad)
    ratio = m.ratio_per_m2[..., joint]
    finite = ratio[np.isfinite(ratio)]
    lo, hi = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
    fig, ax = plt.subplots(figsize=(6.4, 5.0), dpi=110)
    mesh = ax.pcolormesh(t2_deg, t1_deg, ratio, shading="auto", cmap="viridis", vmin=lo, vmax=hi)
    cbar = fig.colorbar(mesh, ax=ax, extend="both")
    k_name = "k_x" if m.axis is Axis.X else "k_y"
    cbar.set_label(f"k_θ{joint + 1} / {k_name}  (N·m/rad per N/m = m²/rad)")
    if m.singular.any():
        ax.contourf(
            t2_deg,
            t1_deg,
            m.singular.astype(float),
            levels=[0.5, 1.5],
            colors="none",
            hatches=["////"],
        )
        ax.contour(t2_deg, t1_deg, m.singular.astype(float), levels=[0.5], colors="red")
    only_infeasible = m.infeasible & ~m.singular & ~m.unreachable
    if only_infeasible.any():
        ax.contourf(
            t2_deg,
            t1_deg,
            only_infeasible.astype(float),
            levels=[0.5, 1.5],
            colors=["white"],
            alpha=0.45,
            hatches=[".."],
        )
    fig_no = PAPER_FIGURE[(m.axis, joint)]
    ax.set_title(
        f"Fig. {fig_no}: k_θ{joint + 1}/{k_name}, {m.method.value}, "
        f"{m.displacement_m * 1000:.0f} mm along {m.axis.value.upper()}\n"
        "red, hatched: singular band; pale, dotted: infeasible; blank: unreachable",
        fontsize=9,
    )
    ax.set_xlabel("θ2 (deg)")
    ax.set_ylabel("θ1 (deg)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
