"""Request and response schemas of the stiffness mapper API (layer: backend app edge).

Numbers are strict: a boolean or a string is not a stiffness, and NaN or infinity is refused.
Values that the mathematics leaves undefined (a joint that does not move in the predicted
motion) are returned as ``null``.
"""

from __future__ import annotations

import math
from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from backend.stiffness import Axis, Method
from backend.stiffness.envelope import EnvelopeShape

Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Stiffness = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=1e6)]
Pair = Annotated[list[Num], Field(min_length=2, max_length=2)]
Angle = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-7.0, le=7.0)]
AnglePair = Annotated[list[Angle], Field(min_length=2, max_length=2)]
"""Two joint angles within about one turn either way (radians): beyond it the trigonometry
loses every digit (1e308 rad) and the error would name whatever broke first."""
OptNum = float | None


def finite_or_none(x: float) -> float | None:
    """JSON has no NaN: undefined values travel as null."""
    return float(x) if math.isfinite(x) else None


class EllipseIn(BaseModel):
    """A target given as an ellipse: two principal stiffnesses and the major axis angle."""

    model_config = ConfigDict(extra="forbid")

    k_major_n_per_m: Stiffness
    k_minor_n_per_m: Stiffness
    angle_rad: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-7.0, le=7.0)]


class MapRequest(BaseModel):
    """One prescription to map: give either k_x, k_y (and k_xy) or an ellipse."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "q_rad": [0.5235987755982988, 0.5235987755982988],
                    "kx_n_per_m": 1500.0,
                    "ky_n_per_m": 1500.0,
                    "kxy_n_per_m": 0.0,
                    "displacement_m": [0.0, 0.03],
                    "method": "paper",
                }
            ]
        },
    )

    q_rad: AnglePair = Field(
        description="reference configuration (theta1, theta2), radians, within [-7, 7]"
    )
    kx_n_per_m: Stiffness | None = Field(default=None, description="k_x, N/m")
    ky_n_per_m: Stiffness | None = Field(default=None, description="k_y, N/m")
    kxy_n_per_m: Num = Field(default=0.0, description="k_xy, N/m")
    ellipse: EllipseIn | None = Field(default=None, description="alternative to k_x/k_y/k_xy")
    displacement_m: Pair = Field(
        default=[0.03, 0.0], description="predicted endpoint displacement (dx, dy), metres"
    )
    method: Method = Method.PAPER
    kd_nms_per_rad: Pair | None = Field(
        default=None, description="damping per joint, N m s/rad (default: from the stiffness)"
    )
    envelope_m: Annotated[float | None, Field(strict=True, allow_inf_nan=False, gt=0, le=0.2)] = (
        Field(
            default=None,
            description="largest displacement the prescription must render, metres (default: the "
            "length of displacement_m); not stored: computed from the displacement when absent",
        )
    )
    envelope_shape: EnvelopeShape | None = Field(
        default=None,
        description="all_directions (default for hybrid) or predicted_line (default for paper "
        "and secant: along the displacement, both ways)",
    )

    @model_validator(mode="after")
    def _one_target(self) -> Self:
        axes = self.kx_n_per_m is not None or self.ky_n_per_m is not None
        if self.ellipse is not None and axes:
            raise ValueError("give either kx_n_per_m/ky_n_per_m or ellipse, not both")
        if self.ellipse is None and (self.kx_n_per_m is None or self.ky_n_per_m is None):
            raise ValueError("kx_n_per_m and ky_n_per_m are required (or give an ellipse)")
        return self


class EllipseOut(BaseModel):
    """Principal decomposition of a stiffness (N/m) and the major axis angle (radians)."""

    k_major_n_per_m: float
    k_minor_n_per_m: float
    angle_rad: float


class Ellipses(BaseModel):
    """Requested and achieved ellipses (achieved is null when the gains are undefined)."""

    requested: EllipseOut
    achieved: EllipseOut | None


class ViolationOut(BaseModel):
    """One violated limit."""

    limit: str
    joint: int | None
    value: float
    bound: float
    unit: str
    message: str


class ForceProfileOut(BaseModel):
    """Force needed to hold the endpoint along the path p0 + s u (exact kinematics)."""

    direction: list[float]
    s_m: list[float]
    force_n: list[list[float]]
    force_along_n: list[float]
    k_plus_n_per_m: float
    k_minus_n_per_m: float
    k_designated_n_per_m: float
    asymmetry: float


class AmplitudeAccuracyOut(BaseModel):
    """What the endpoint feels at one displacement amplitude through the command path."""

    amplitude_m: float
    achieved_k_n_per_m: list[list[OptNum]]
    achieved: EllipseOut | None
    worst_error: float | None
    quantisation_floor: float | None
    worst_direction: list[float]


class EnvelopeOut(BaseModel):
    """The worst values over the envelope (what the feasibility verdict checked)."""

    envelope_m: float
    shape: str
    tau_command_nm: list[float]
    tau_ff_nm: list[float]
    tau_measured_nm: list[float]
    force_n: float
    singularity_margin_rad: float
    reachable: bool


class MapResponse(BaseModel):
    """The mapped prescription. ``achieved_k_n_per_m``, ``ellipse.achieved`` and ``worst_error``
    are the command path's (the law the control process runs through the motor protocol's
    quantisation), at the worst of the reported amplitudes; ``ideal_*`` are the law's alone."""

    method: Method
    p0_m: list[float]
    k_theta_nm_per_rad: list[OptNum]
    kd_nms_per_rad: list[float]
    delta_q_rad: list[float]
    joint_motion_share: list[OptNum]
    kq_nm_per_rad: list[list[float]]
    target_k_n_per_m: list[list[float]]
    achieved_k_n_per_m: list[list[OptNum]]
    gains_only_k_n_per_m: list[list[OptNum]]
    ellipse: Ellipses
    worst_error: float | None
    reachability_residual: float
    force_profile: ForceProfileOut
    feasible: bool
    violations: list[ViolationOut]
    ideal_k_n_per_m: list[list[OptNum]] = Field(default_factory=list)
    ideal_worst_error: float | None = None
    by_amplitude: list[AmplitudeAccuracyOut] = Field(default_factory=list)
    host_delay_s: float | None = None
    envelope: EnvelopeOut | None = None


class MapsRequest(BaseModel):
    """Workspace maps over a theta1 x theta2 grid covering the joint limits."""

    model_config = ConfigDict(extra="forbid")

    method: Method = Method.PAPER
    kx_n_per_m: Stiffness = 1000.0
    ky_n_per_m: Stiffness = 1000.0
    kxy_n_per_m: Num = 0.0
    axis: Axis = Axis.X
    displacement_m: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=0.2)] = 0.03
    step_rad: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=0.5)] = (
        math.pi / 180.0
    )


class MapsResponse(BaseModel):
    """Grids are indexed [i1][i2] with theta1_rad[i1], theta2_rad[i2]."""

    method: Method
    axis: Axis
    theta1_rad: list[float]
    theta2_rad: list[float]
    ratio_theta1_m2_per_rad: list[list[OptNum]]
    ratio_theta2_m2_per_rad: list[list[OptNum]]
    worst_error: list[list[OptNum]]
    singular: list[list[bool]]
    unreachable: list[list[bool]]
    infeasible: list[list[bool]]
    ideal_worst_error: list[list[OptNum]] = Field(default_factory=list)


class PoseRequest(BaseModel):
    """A pose of the arm, given as the hand's position on the table or as joint angles."""

    model_config = ConfigDict(extra="forbid")

    hand_m: Pair | None = Field(
        default=None, description="the hand (endpoint) on the table (x, y), metres, base frame"
    )
    q_rad: AnglePair | None = Field(default=None, description="joint angles, radians")

    @model_validator(mode="after")
    def _one(self) -> Self:
        if (self.hand_m is None) == (self.q_rad is None):
            raise ValueError("give the hand's position or the joint angles (one of them)")
        return self


class PoseResponse(BaseModel):
    """The pose both ways, on the arm's working elbow branch (cos(theta1 - theta2) >= 0)."""

    hand_m: list[float] = Field(description="the hand (endpoint) position (x, y), metres")
    q_rad: list[float] = Field(description="joint angles (theta1, theta2), radians")
    singularity_margin_rad: float = Field(
        description="angular distance from a singular pose (pi/2: links perpendicular)"
    )
    within_joint_limits: bool
    reach_m: list[float] = Field(description="the hand's reach: smallest and largest radius, m")
    link_lengths_m: list[float]
