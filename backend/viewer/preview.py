"""What a dragged slider previews: the requested ellipse and the one the mapper predicts the arm
will achieve (layer: backend viewer, pure numpy on the mapper). Nothing is applied here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.stiffness import AK70_10, ClinicCaps, MotorLimits, map_stiffness
from backend.viewer.scene import EllipseDrawing, ellipse_drawing
from backend.viewer.state import PrescriptionRequest
from hardware.arm import ArmGeometry, ArmModelError, forward_kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Preview:
    """A previewed prescription.

    Attributes:
        requested: the requested ellipse about p0.
        achieved: the predicted achieved ellipse, or None when the mapping failed.
        feasible: the mapper found no violated limit.
        text_md: k_theta, worst directional error and every violation (markdown).
    """

    requested: EllipseDrawing
    achieved: EllipseDrawing | None
    feasible: bool
    text_md: str


def preview_prescription(
    geometry: ArmGeometry,
    q0_rad: FloatArray,
    request: PrescriptionRequest,
    *,
    motors: tuple[MotorLimits, MotorLimits] = (AK70_10, AK70_10),
    caps: ClinicCaps | None = None,
) -> Preview:
    """Map ``request`` at ``q0_rad`` (2,), radians, and draw both ellipses; never raises for a
    bad pose or an infeasible target (the text says why)."""
    k = request.k_n_per_m()
    p0 = forward_kinematics(geometry, q0_rad)
    requested = ellipse_drawing(k, p0)
    try:
        result = map_stiffness(
            geometry, q0_rad, k, np.asarray(request.d_m), request.method, motors=motors, caps=caps
        )
    except (ValueError, ArmModelError) as exc:
        return Preview(requested, None, False, f"**Preview: cannot map here** — {exc}")
    achieved = (
        None if result.achieved_ellipse is None else ellipse_drawing(result.k_achieved_n_per_m, p0)
    )
    kt = result.k_theta_nm_per_rad
    lines = [
        f"**Preview ({request.method.value})** — not applied",
        f"k_θ = {kt[0]:.1f}, {kt[1]:.1f} N·m/rad; worst directional error "
        + ("∞" if not math.isfinite(result.worst_error) else f"{100 * result.worst_error:.0f} %"),
    ]
    if result.violations:
        lines.append("**Infeasible:** " + "; ".join(v.message for v in result.violations))
    return Preview(requested, achieved, result.feasible, "  \n".join(lines))
