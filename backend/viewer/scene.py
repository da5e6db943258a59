"""The scene model: every drawable of the 3D view, from one state value (layer: backend viewer,
pure numpy).

Nothing here knows viser: :func:`build_scene` turns a :class:`~backend.viewer.state.ViewerState`
into plain arrays (base frame, metres, the arm's plane z = 0) that :mod:`backend.viewer.server`
pushes to the browser. Tests compare these numbers with forward kinematics and the mapper.

Drawing conventions (written once):

- **Stiffness ellipses** are drawn about the reference point p0 with semi-axes along the
  principal directions of K and lengths proportional to the principal stiffnesses:
  ``ELLIPSE_M_PER_N_PER_M`` metres per N/m (50 mm per 1000 N/m), the same scale for the requested
  and the achieved ellipse. A semi-axis longer than ``ELLIPSE_MAX_RADIUS_M`` is drawn at that
  length and flagged ``off_scale`` (the legend still prints the true value). A negative principal
  value (an indefinite achieved stiffness) is drawn with its magnitude and flagged.
- **Force arrow** starts at the endpoint; ``FORCE_M_PER_N`` metres per newton (4 mm per N).
  The force is the one the patient applies on the endpoint (see
  :mod:`backend.stiffness.target`).
- **Predicted displacement** (paper/secant only) is drawn at true scale from p0 to p0 + d.
- **Exercise** (when one runs): each path is drawn as given (the service's geometry, metres);
  each target as a ring of the reach tolerance (at least ``TARGET_MIN_RADIUS_M``) about its
  centre; the cue (the current target, or the moving point of a traced path) as a highlighted
  disc of the same radius; the spring's moving reference point as a small sphere in its own
  colour. The legend and the banner say the progress (trial k of n), the commanded stiffness
  scale and whether the reference is leading the patient now.
- **Four-bar** (geometric assumption, not measured from the CAD): a parallelogram O-E-C-A.
  Motor 2 at the base O turns the input link O->A of length ``input_link_m``; a crank E->C of the
  same length is rigidly fixed to link 2 at the elbow E, and the coupler A->C is parallel to
  link 1 and as long. At the zero pose the input link points ``fourbar_offset_rad`` from -Y,
  rotated counter-clockwise (towards +X); it turns with theta2, so its direction is
  (sin(theta2 + offset), -cos(theta2 + offset)) for every theta1.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.exercises import ExerciseKind, ExerciseMode
from backend.stiffness import Ellipse, Method, ellipse_of
from backend.viewer.state import ExerciseView, SessionState, ViewerState
from hardware.arm import ArmGeometry, forward_kinematics

FloatArray = NDArray[np.float64]

ELLIPSE_M_PER_N_PER_M = 5.0e-5
"""Stiffness-ellipse scale: semi-axis length in metres per N/m of principal stiffness."""
ELLIPSE_MAX_RADIUS_M = 0.30
"""Longest semi-axis drawn; longer ones are clipped to this and flagged ``off_scale``."""
FORCE_M_PER_N = 0.004
"""Force-arrow scale, metres per newton."""
FORCE_MIN_DRAWN_N = 0.05
"""Forces smaller than this are not drawn (an arrow of zero length has no direction)."""
ELLIPSE_SAMPLES = 96
TARGET_MIN_RADIUS_M = 0.008
"""Smallest drawn target radius (a target must stay visible with a tight tolerance)."""
TARGET_SAMPLES = 48

KIND_TEXT = {
    ExerciseKind.REACH: "Reaching",
    ExerciseKind.TRACE: "Path tracing",
    ExerciseKind.FREE: "Free exploration",
}
MODE_TEXT = {
    ExerciseMode.PASSIVE: "passive",
    ExerciseMode.ASSIST_AS_NEEDED: "assist-as-needed",
    ExerciseMode.ACTIVE: "active",
}


@dataclass(frozen=True, slots=True)
class ArmDrawing:
    """Positions of the arm's parts, base frame, metres, each shape (2,).

    Attributes:
        base_m: the shoulder / motor axis O (the origin).
        elbow_m: E, the end of link 1.
        endpoint_m: the endpoint (handle), forward kinematics of q.
        input_tip_m: A, the tip of the four-bar's input link.
        crank_tip_m: C, the tip of link 2's crank (the coupler runs A -> C).
    """

    base_m: FloatArray
    elbow_m: FloatArray
    endpoint_m: FloatArray
    input_tip_m: FloatArray
    crank_tip_m: FloatArray

    def links_m(self) -> FloatArray:
        """Link 1 and link 2 as segments, shape (2, 2, 2): [segment, start/end, xy]."""
        return np.array([[self.base_m, self.elbow_m], [self.elbow_m, self.endpoint_m]])

    def fourbar_m(self) -> FloatArray:
        """Input link O->A, coupler A->C and crank E->C as segments, shape (3, 2, 2)."""
        return np.array(
            [
                [self.base_m, self.input_tip_m],
                [self.input_tip_m, self.crank_tip_m],
                [self.elbow_m, self.crank_tip_m],
            ]
        )


@dataclass(frozen=True, slots=True)
class EllipseDrawing:
    """A stiffness ellipse as drawn.

    Attributes:
        ellipse: the principal decomposition (N/m, rad) from :func:`backend.stiffness.ellipse_of`.
        centre_m: p0, shape (2,).
        semi_axes_m: drawn semi-axis vectors, shape (2, 2): row 0 along the major principal
            direction, row 1 along the minor one; lengths |k| * ELLIPSE_M_PER_N_PER_M (clipped).
        curve_m: closed outline, shape (ELLIPSE_SAMPLES + 1, 2) (first point repeated last).
        off_scale: a semi-axis was clipped to ELLIPSE_MAX_RADIUS_M.
        indefinite: the minor principal value is not positive (not a real spring).
    """

    ellipse: Ellipse
    centre_m: FloatArray
    semi_axes_m: FloatArray
    curve_m: FloatArray
    off_scale: bool
    indefinite: bool


@dataclass(frozen=True, slots=True)
class ArrowDrawing:
    """An arrow from ``start_m`` to ``end_m`` (each (2,), metres) with its legend text."""

    start_m: FloatArray
    end_m: FloatArray
    label: str


@dataclass(frozen=True, slots=True)
class ExerciseDrawing:
    """The running exercise as drawn (base frame, metres).

    Attributes:
        paths_m: the paths, each shape (n, 2), equal to the exercise's geometry.
        targets_m: target centres, shape (k, 2), equal to the exercise's geometry.
        target_radius_m: radius of the target rings and the cue disc.
        target_rings_m: ring outlines, shape (k, TARGET_SAMPLES + 1, 2) (closed).
        cue_m: the highlighted cue (2,), or None between trials / in free exploration.
        cue_index: the target the cue is on (within the radius), or None.
        reference_m: the spring's moving reference point (2,).
        progress_text: one line for the banner (trial k of n, assistance, assisted now).
        legend_md: the exercise's legend lines (markdown).
    """

    paths_m: tuple[FloatArray, ...]
    targets_m: FloatArray
    target_radius_m: float
    target_rings_m: FloatArray
    cue_m: FloatArray | None
    cue_index: int | None
    reference_m: FloatArray
    progress_text: str
    legend_md: str


class BannerLevel(enum.StrEnum):
    """Colour of the session banner."""

    INFO = "info"  # grey: no session / idle
    ACTIVE = "active"  # green: armed, rendering a prescription
    ALARM = "alarm"  # red: e-stop, fault or any alarm


@dataclass(frozen=True, slots=True)
class Banner:
    """The session banner: a colour level and its text."""

    level: BannerLevel
    text: str


@dataclass(frozen=True, slots=True)
class Scene:
    """Every state-dependent drawable of one frame.

    Attributes:
        arm: the arm's parts.
        reference_m: p0 = p(q0), shape (2,), or None without a prescription.
        requested: the requested stiffness ellipse, or None.
        achieved: the achieved stiffness ellipse, or None.
        force: the endpoint force arrow, or None when below FORCE_MIN_DRAWN_N.
        displacement: the predicted displacement arrow (paper/secant only), or None.
        hand_target_m: the simulated hand, shape (2,), or None.
        banner: the session banner.
        legend_md: the legend (markdown, principal values in N/m).
        exercise: the running exercise, or None.
    """

    arm: ArmDrawing
    reference_m: FloatArray | None
    requested: EllipseDrawing | None
    achieved: EllipseDrawing | None
    force: ArrowDrawing | None
    displacement: ArrowDrawing | None
    hand_target_m: FloatArray | None
    banner: Banner
    legend_md: str
    exercise: ExerciseDrawing | None = None


@dataclass(frozen=True, slots=True)
class WorkspaceDrawing:
    """The static workspace outlines, base frame, metres.

    Attributes:
        annulus_m: inner and outer circle of the reachable annulus |l1 - l2| <= r <= l1 + l2,
            shape (2, n, 2) (closed polylines).
        limit_region_m: outline of the region reachable within the joint limits, as polylines:
            the images of the four edges of the joint-limit box and of the singular lines
            (theta1 - theta2 = +-90 deg) inside it, each shape (m, 2).
    """

    annulus_m: FloatArray
    limit_region_m: tuple[FloatArray, ...]


def arm_drawing(geometry: ArmGeometry, q_rad: FloatArray) -> ArmDrawing:
    """The arm's parts at joint angles ``q_rad`` (2,), radians (see the module's four-bar note)."""
    t1, t2 = float(q_rad[0]), float(q_rad[1])
    base = np.zeros(2)
    elbow = geometry.l1_m * np.array([math.cos(t1), math.sin(t1)])
    endpoint = forward_kinematics(geometry, q_rad)
    phi = t2 + geometry.fourbar_offset_rad
    crank = geometry.input_link_m * np.array([math.sin(phi), -math.cos(phi)])
    return ArmDrawing(
        base_m=base,
        elbow_m=elbow,
        endpoint_m=endpoint,
        input_tip_m=base + crank,
        crank_tip_m=elbow + crank,
    )


def ellipse_drawing(k_n_per_m: FloatArray, centre_m: FloatArray) -> EllipseDrawing:
    """Draw the stiffness ``k_n_per_m`` (2, 2), N/m, about ``centre_m`` (2,) (see the module)."""
    ell = ellipse_of(k_n_per_m)
    a = ell.angle_rad
    e_major = np.array([math.cos(a), math.sin(a)])
    e_minor = np.array([-math.sin(a), math.cos(a)])
    lengths = ELLIPSE_M_PER_N_PER_M * np.abs([ell.k_major_n_per_m, ell.k_minor_n_per_m])
    off_scale = bool(np.any(lengths > ELLIPSE_MAX_RADIUS_M))
    lengths = np.minimum(lengths, ELLIPSE_MAX_RADIUS_M)
    semi = np.array([lengths[0] * e_major, lengths[1] * e_minor])
    t = np.linspace(0.0, 2.0 * math.pi, ELLIPSE_SAMPLES + 1)
    curve = centre_m + np.cos(t)[:, None] * semi[0] + np.sin(t)[:, None] * semi[1]
    curve[-1] = curve[0]
    return EllipseDrawing(
        ellipse=ell,
        centre_m=np.asarray(centre_m, dtype=np.float64),
        semi_axes_m=semi,
        curve_m=curve,
        off_scale=off_scale,
        indefinite=ell.k_minor_n_per_m <= 0.0,
    )


def _legend_line(name: str, drawing: EllipseDrawing | None) -> str:
    if drawing is None:
        return f"**{name}**: —"
    e = drawing.ellipse
    flags = []
    if drawing.indefinite:
        flags.append("not a spring: minor value ≤ 0")
    if drawing.off_scale:
        flags.append("drawn off scale")
    extra = f" ({'; '.join(flags)})" if flags else ""
    return (
        f"**{name}**: {e.k_major_n_per_m:.0f} / {e.k_minor_n_per_m:.0f} N/m "
        f"at {math.degrees(e.angle_rad):+.0f}°{extra}"
    )


def legend_markdown(
    requested: EllipseDrawing | None, achieved: EllipseDrawing | None, force: ArrowDrawing | None
) -> str:
    """The legend: principal values (major / minor, N/m) and major-axis angle of both ellipses."""
    lines = [
        _legend_line("Requested (blue)", requested),
        _legend_line("Achieved (orange)", achieved),
        f"**Force (green)**: {force.label}" if force is not None else "**Force (green)**: < 0.05 N",
        f"Scale: ellipse {ELLIPSE_M_PER_N_PER_M * 1e6:.0f} mm per 1000 N/m; "
        f"force {FORCE_M_PER_N * 1e3:.0f} mm per N",
    ]
    return "  \n".join(lines)


def exercise_progress_text(ex: ExerciseView) -> str:
    """One line: kind and mode, trial k of n (or time), the stiffness scale, assisted now."""
    head = f"{KIND_TEXT[ex.kind]} ({MODE_TEXT[ex.mode]})"
    if ex.kind is ExerciseKind.FREE:
        progress = f"{ex.elapsed_s:.0f} of {ex.duration_s:.0f} s"
    elif ex.finished:
        progress = f"finished: {ex.trials_succeeded} of {ex.n_trials} trials succeeded"
    else:
        k = ex.trials_ended + 1 if ex.trial_index is None else ex.trial_index + 1
        progress = f"trial {min(k, ex.n_trials)} of {ex.n_trials}"
    parts = [head, progress, f"stiffness {100.0 * ex.k_scale:.0f} %"]
    if ex.assisted:
        parts.append("assisted now")
    return " · ".join(parts)


def exercise_legend(ex: ExerciseView) -> str:
    """The exercise's legend lines: progress, assistance level, what each colour is."""
    who = " — virtual patient" if ex.virtual_patient else ""
    lines = [
        f"**Exercise**: {exercise_progress_text(ex)}{who}",
        f"Trials ended {ex.trials_ended} of {ex.n_trials}, succeeded {ex.trials_succeeded}; "
        f"{ex.elapsed_s:.0f} of {ex.duration_s:.0f} s",
        f"Assistance: stiffness scale now {ex.k_scale:.2f}, level {ex.assistance_k_scale:.2f}, "
        f"mean {ex.mean_k_scale:.2f} (1 = the prescription); "
        + ("**assisted now** (the reference leads)" if ex.assisted else "not assisted now"),
        "**Path** (teal), **targets** (rings), **current target** (gold), "
        "**moving reference** (cyan)",
    ]
    return "  \n".join(lines)


def _rings_m(centres_m: FloatArray, radius_m: float) -> FloatArray:
    t = np.linspace(0.0, 2.0 * math.pi, TARGET_SAMPLES + 1)
    circle = radius_m * np.stack((np.cos(t), np.sin(t)), axis=-1)
    rings: FloatArray = centres_m[:, None, :] + circle[None, :, :]
    rings[:, -1] = rings[:, 0]
    return rings


def exercise_drawing(ex: ExerciseView) -> ExerciseDrawing:
    """Draw the exercise (see the module's conventions)."""
    radius = max(ex.target_radius_m, TARGET_MIN_RADIUS_M)
    targets = ex.targets_m.copy()
    cue = None if ex.p_cue_m is None or ex.finished else ex.p_cue_m.copy()
    cue_index = None
    if cue is not None and targets.shape[0]:
        dist = np.hypot(*(targets - cue).T)
        nearest = int(np.argmin(dist))
        if dist[nearest] <= radius:
            cue_index = nearest
    return ExerciseDrawing(
        paths_m=tuple(p.copy() for p in ex.paths_m),
        targets_m=targets,
        target_radius_m=radius,
        target_rings_m=_rings_m(targets, radius),
        cue_m=cue,
        cue_index=cue_index,
        reference_m=ex.p_ref_m.copy(),
        progress_text=exercise_progress_text(ex),
        legend_md=exercise_legend(ex),
    )


def banner_of(state: ViewerState) -> Banner:
    """Banner colour and text: red for e-stop, fault or any alarm; green when armed."""
    labels = {
        SessionState.NO_SESSION: "No session",
        SessionState.IDLE: "Session open — motors off",
        SessionState.ARMED: "ARMED — rendering the prescription",
        SessionState.ESTOPPED: "E-STOP — safe state; recover and re-arm to continue",
        SessionState.FAULT: "FAULT — safe state; acknowledge to continue",
    }
    text = labels[state.session_state]
    if state.simulated:
        text += " (simulator)"
    if state.exercise is not None:
        text += " — " + exercise_progress_text(state.exercise)
    if state.alarms:
        text += " — ALARM: " + "; ".join(state.alarms)
    if state.alarms or state.session_state in (SessionState.ESTOPPED, SessionState.FAULT):
        level = BannerLevel.ALARM
    elif state.session_state is SessionState.ARMED:
        level = BannerLevel.ACTIVE
    else:
        level = BannerLevel.INFO
    return Banner(level=level, text=text)


def force_arrow(endpoint_m: FloatArray, force_n: FloatArray, source: str) -> ArrowDrawing | None:
    """The endpoint force arrow (module scale), or None below FORCE_MIN_DRAWN_N."""
    magnitude = float(np.hypot(force_n[0], force_n[1]))
    if magnitude < FORCE_MIN_DRAWN_N:
        return None
    return ArrowDrawing(
        start_m=endpoint_m.copy(),
        end_m=endpoint_m + FORCE_M_PER_N * force_n,
        label=f"{magnitude:.1f} N ({source})",
    )


def build_scene(geometry: ArmGeometry, state: ViewerState) -> Scene:
    """Every state-dependent drawable of one frame (pure; see the module's conventions)."""
    arm = arm_drawing(geometry, state.q_rad)
    reference = None if state.q0_rad is None else forward_kinematics(geometry, state.q0_rad)
    requested = achieved = None
    displacement = None
    if reference is not None:
        if state.k_target_n_per_m is not None:
            requested = ellipse_drawing(state.k_target_n_per_m, reference)
        if state.k_achieved_n_per_m is not None:
            achieved = ellipse_drawing(state.k_achieved_n_per_m, reference)
        if state.d_m is not None and state.method in (Method.PAPER, Method.SECANT):
            displacement = ArrowDrawing(
                start_m=reference.copy(),
                end_m=reference + state.d_m,
                label=f"predicted displacement {np.hypot(*state.d_m) * 1e3:.0f} mm",
            )
    force = force_arrow(arm.endpoint_m, state.force_n, state.force_source)
    exercise = None if state.exercise is None else exercise_drawing(state.exercise)
    legend = legend_markdown(requested, achieved, force)
    if exercise is not None:
        legend += "  \n" + exercise.legend_md
    return Scene(
        arm=arm,
        reference_m=reference,
        requested=requested,
        achieved=achieved,
        force=force,
        displacement=displacement,
        hand_target_m=None if state.hand_target_m is None else state.hand_target_m.copy(),
        banner=banner_of(state),
        legend_md=legend,
        exercise=exercise,
    )


def workspace_drawing(geometry: ArmGeometry, *, samples: int = 121) -> WorkspaceDrawing:
    """The annulus circles and the outline of the joint-limit region (sampled, ``samples`` each).

    The image of the joint-limit box under forward kinematics is bounded by the images of the
    box's edges and of the singular lines inside it (where the map folds; those land on the
    annulus circles).
    """
    t = np.linspace(0.0, 2.0 * math.pi, samples)
    circle = np.stack((np.cos(t), np.sin(t)), axis=-1)
    annulus = np.array([geometry.r_min_m * circle, geometry.r_max_m * circle])
    lo, hi = geometry.q_min_rad, geometry.q_max_rad
    s = np.linspace(0.0, 1.0, samples)
    a1 = lo[0] + s * (hi[0] - lo[0])
    a2 = lo[1] + s * (hi[1] - lo[1])
    edges_q = [
        np.stack((a1, np.full_like(s, lo[1])), axis=-1),
        np.stack((np.full_like(s, hi[0]), a2), axis=-1),
        np.stack((a1[::-1], np.full_like(s, hi[1])), axis=-1),
        np.stack((np.full_like(s, lo[0]), a2[::-1]), axis=-1),
    ]
    polylines = [forward_kinematics(geometry, q) for q in edges_q]
    for offset in (0.5 * math.pi, -0.5 * math.pi):
        # theta2 = theta1 - offset, clipped to the box.
        t1_lo = max(lo[0], lo[1] + offset)
        t1_hi = min(hi[0], hi[1] + offset)
        if t1_lo < t1_hi:
            t1 = np.linspace(t1_lo, t1_hi, samples)
            polylines.append(forward_kinematics(geometry, np.stack((t1, t1 - offset), axis=-1)))
    return WorkspaceDrawing(annulus_m=annulus, limit_region_m=tuple(polylines))


def polyline_segments(points_m: FloatArray, *, z_m: float = 0.0) -> NDArray[np.float32]:
    """A polyline (n, 2) as n - 1 line segments in 3-D, shape (n - 1, 2, 3), float32."""
    p = np.asarray(points_m, dtype=np.float64)
    seg = np.empty((p.shape[0] - 1, 2, 3), dtype=np.float32)
    seg[:, 0, :2] = p[:-1]
    seg[:, 1, :2] = p[1:]
    seg[:, :, 2] = z_m
    return seg


def segments_3d(segments_m: FloatArray, *, z_m: float = 0.0) -> NDArray[np.float32]:
    """Planar segments (n, 2, 2) lifted to z = ``z_m``, shape (n, 2, 3), float32."""
    s = np.asarray(segments_m, dtype=np.float64)
    out = np.empty((*s.shape[:-1], 3), dtype=np.float32)
    out[..., :2] = s
    out[..., 2] = z_m
    return out
