"""The viser server of the live 3D view (layer: backend viewer; viser on loopback only).

:class:`ViewerService` owns one :class:`viser.ViserServer` bound to 127.0.0.1 on a free port
(the browser reaches it only through :mod:`backend.viewer.proxy`), a render thread that reads
the latest :class:`~backend.viewer.state.ViewerState` from an injected ``get_state`` callable and
applies each frame's scene updates atomically (``server.atomic()``), and the controls.

Safety and trust (see shared/design/SAFETY.md): the view is never in the safety path. Every
action goes to an injected callback of the service, which commits it through the same
prescription/session logic as the REST API; the viewer only previews. Every value from a viser
control is validated here (:mod:`backend.viewer.controls`); viewers without control see the
controls disabled and the server refuses Apply and the hand from them anyway. The e-stop is
accepted from any authenticated viewer (rule 7). The share link is disabled server-side.

Callbacks may be plain functions or return awaitables; awaitables run on the event loop that
was running when :meth:`ViewerService.start` was called (the service's loop), never on viser's.
"""

from __future__ import annotations

import asyncio
import html
import inspect
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import viser
import viser.uplot
from viser import _messages as viser_messages
from viser.infra import WebsockClientConnection

from backend.stiffness import AK70_10, ClinicCaps, MotorLimits
from backend.viewer.controls import (
    AXIS_OPTIONS,
    METHOD_OPTIONS,
    ControlLimits,
    ControlValues,
    validated,
    values_from_state,
)
from backend.viewer.plots import PlotHistory, axis_of
from backend.viewer.preview import preview_prescription
from backend.viewer.registry import TOKEN_HEADER, ConnectionRegistry
from backend.viewer.scene import (
    BannerLevel,
    EllipseDrawing,
    ExerciseDrawing,
    Scene,
    build_scene,
    polyline_segments,
    segments_3d,
    workspace_drawing,
)
from backend.viewer.state import ApplyResult, PrescriptionRequest, ViewerState
from hardware.arm import ArmGeometry

__all__ = [
    "ApplyPrescription",
    "EStop",
    "GetState",
    "HoldsControl",
    "SetHandTarget",
    "ViewerService",
    "ViewerStats",
]

_log = logging.getLogger(__name__)

T = TypeVar("T")

GetState = Callable[[], ViewerState | None]
"""The latest state (cheap, thread-safe, never blocks on the control loop)."""
ApplyPrescription = Callable[[object, PrescriptionRequest], ApplyResult | Awaitable[ApplyResult]]
"""Commit a prescription for ``principal`` through the service's prescription logic."""
EStop = Callable[[object], object]
"""Trigger the software e-stop for ``principal`` (any authenticated viewer)."""
SetHandTarget = Callable[[object, tuple[float, float] | None], object]
"""Simulation only: pull the endpoint towards the hand at (x, y) m, or release it (None)."""
HoldsControl = Callable[[object], bool]
"""Whether ``principal`` holds the control lease now (cheap, thread-safe)."""

# Colours (RGB). Lines are unlit in the browser, so these are the exact rendered pixel colours.
COLOR_LINK = (45, 52, 64)
COLOR_FOURBAR = (125, 135, 150)
COLOR_JOINT = (30, 34, 40)
COLOR_REQUESTED = (25, 95, 230)
COLOR_ACHIEVED = (245, 125, 10)
COLOR_PREVIEW_REQUESTED = (120, 170, 255)
COLOR_PREVIEW_ACHIEVED = (255, 190, 120)
COLOR_FORCE = (20, 150, 70)
COLOR_DISPLACEMENT = (135, 60, 205)
COLOR_WORKSPACE = (200, 203, 208)
COLOR_LIMITS = (150, 155, 162)
COLOR_HAND = (220, 40, 120)
COLOR_PATH = (40, 150, 150)
COLOR_TARGET = (30, 95, 100)
COLOR_CUE = (240, 190, 20)
COLOR_EXERCISE_REFERENCE = (0, 175, 230)
BANNER_COLORS = {
    BannerLevel.INFO: ("#e9ecef", "#212529"),
    BannerLevel.ACTIVE: ("#2b8a3e", "#ffffff"),
    BannerLevel.ALARM: ("#c92a2a", "#ffffff"),
}

_CONTROL_REFRESH_S = 0.25
_CALLBACK_TIMEOUT_S = 10.0
# Heights above the arm's plane (the camera looks down -Z): ellipses and arrows over the links.
_Z_ACHIEVED = 0.020
_Z_REQUESTED = 0.022
_Z_ARROWS = 0.026
_Z_REFERENCE = 0.030
# The exercise lies under the ellipses; its moving reference point above everything.
_Z_PATH = 0.010
_Z_TARGETS = 0.012
_Z_CUE = 0.036  # over the endpoint's sphere, which covers the cue once the patient is there
_CUE_RING_EXTRA_M = 0.006  # the cue ring lies just outside the target ring
_Z_EXERCISE_REFERENCE = 0.034


@dataclass
class ViewerStats:
    """Counters of the render thread (read by the benchmark; approximate, unlocked)."""

    frames: int = 0
    plot_updates: int = 0
    frame_time_s: list[float] = field(default_factory=list)
    overruns: int = 0
    failed_frames: int = 0


def _refuse_share(*_args: object, **_kwargs: object) -> None:
    _log.warning("viewer: a share-link request was refused (share links are disabled)")
    return None


class _ClientPanel:
    """One browser's own controls (client-scoped GUI and scene nodes)."""

    def __init__(self, service: ViewerService, client: viser.ClientHandle, principal: object):
        self.service = service
        self.client = client
        self.principal = principal
        self.lock = threading.RLock()
        state = service.latest_state()
        self.values = (
            ControlValues()
            if state is None
            else values_from_state(state.k_target_n_per_m, state.method, state.d_m, service.limits)
        )
        self.has_control: bool | None = None
        self.dragging = False
        self.hand: viser.TransformControlsHandle | None = None
        limits = service.limits
        gui = client.gui
        self.status = gui.add_markdown("", order=3)
        with gui.add_folder("Prescription", order=10):
            self.k1 = gui.add_slider(
                "k_x (N/m)",
                min=limits.k_min_n_per_m,
                max=limits.k_max_n_per_m,
                step=limits.k_step_n_per_m,
                initial_value=self.values.k1_n_per_m,
                hint="Principal stiffness along the ellipse's first axis (X at 0°)",
            )
            self.k2 = gui.add_slider(
                "k_y (N/m)",
                min=limits.k_min_n_per_m,
                max=limits.k_max_n_per_m,
                step=limits.k_step_n_per_m,
                initial_value=self.values.k2_n_per_m,
                hint="Principal stiffness along the ellipse's second axis (Y at 0°)",
            )
            self.angle = gui.add_slider(
                "Orientation (°)",
                min=-limits.angle_max_deg,
                max=limits.angle_max_deg,
                step=1.0,
                initial_value=self.values.angle_deg,
            )
            self.method = gui.add_dropdown(
                "Method", METHOD_OPTIONS, initial_value=self.values.method
            )
            self.axis = gui.add_dropdown(
                "Predicted move",
                AXIS_OPTIONS,
                initial_value=self.values.axis,
                hint="Direction of the 30 mm predicted displacement (paper/secant)",
            )
            self.apply = gui.add_button("Apply", color="blue", icon=viser.Icon.CHECK)
            self.preview_md = gui.add_markdown("")
        self.inputs: tuple[Any, ...] = (self.k1, self.k2, self.angle, self.method, self.axis)
        for handle in self.inputs:
            handle.on_update(self._on_input)
        self.apply.on_click(self._on_apply)

    # -- control permission ------------------------------------------------------------------
    def refresh(self, state: ViewerState | None) -> None:
        """Enable the controls iff this viewer holds control; show the hand in simulation."""
        has = self.service.holds_control_safe(self.principal)
        with self.lock:
            if has != self.has_control:
                self.has_control = has
                for handle in (*self.inputs, self.apply):
                    handle.disabled = not has
                self.status.content = (
                    "**You hold control.**"
                    if has
                    else "*View only — another therapist (or "
                    "nobody) holds control. E-stop is available.*"
                )
            want_hand = has and state is not None and state.simulated
            if want_hand and self.hand is None:
                self._add_hand(state)
            elif not want_hand and self.hand is not None:
                self.hand.remove()
                self.hand = None
                self.service.call_hand(self.principal, None)
            if self.hand is not None and not self.dragging and state is not None:
                p = self.service.geometry_endpoint(state)
                self.hand.position = (float(p[0]), float(p[1]), 0.0)

    def _add_hand(self, state: ViewerState | None) -> None:
        r = self.service.geometry.r_max_m
        p = (0.0, 0.0) if state is None else tuple(self.service.geometry_endpoint(state))
        hand = self.client.scene.add_transform_controls(
            "/hand_control",
            scale=0.12,
            active_axes=(True, True, False),
            disable_rotations=True,
            translation_limits=((-r, r), (-r, r), (0.0, 0.0)),
            depth_test=False,
            position=(float(p[0]), float(p[1]), 0.0),
        )
        hand.on_update(self._on_hand)
        self.hand = hand

    # -- callbacks (viser's thread pool) -----------------------------------------------------
    def _raw_values(self) -> dict[str, object]:
        return {
            "k1": self.k1.value,
            "k2": self.k2.value,
            "angle": self.angle.value,
            "method": self.method.value,
            "axis": self.axis.value,
        }

    def _write_back(self, values: ControlValues) -> None:
        # Only write what differs: each write is broadcast to this client.
        pairs: tuple[tuple[Any, object], ...] = (
            (self.k1, values.k1_n_per_m),
            (self.k2, values.k2_n_per_m),
            (self.angle, values.angle_deg),
            (self.method, values.method),
            (self.axis, values.axis),
        )
        for handle, value in pairs:
            if handle.value != value:
                handle.value = value

    def _on_input(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return  # our own write-back: viser calls update callbacks synchronously on assignment
        principal = self.service.registry.principal_of(event.client_id)
        with self.lock:
            if principal is None or not self.service.holds_control_safe(principal):
                # Read-only viewer: the browser should not have sent this; undo it.
                self._write_back(self.values)
                return
            self.values = validated(self._raw_values(), self.service.limits, self.values)
            self._write_back(self.values)
            values = self.values
        self._show_preview(values)

    def _show_preview(self, values: ControlValues) -> None:
        state = self.service.latest_state()
        q0 = None if state is None else (state.q0_rad if state.q0_rad is not None else state.q_rad)
        scene = self.client.scene
        if q0 is None:
            self.preview_md.content = "*No arm state yet: nothing to preview.*"
            return
        preview = preview_prescription(
            self.service.geometry,
            q0,
            values.request(self.service.limits),
            motors=self.service.motors,
            caps=self.service.caps,
        )
        with self.client.atomic():
            _ellipse_node(
                scene,
                "/preview/requested",
                preview.requested,
                COLOR_PREVIEW_REQUESTED,
                0.004,
                _Z_REQUESTED + 0.003,
            )
            if preview.achieved is not None:
                _ellipse_node(
                    scene,
                    "/preview/achieved",
                    preview.achieved,
                    COLOR_PREVIEW_ACHIEVED,
                    0.004,
                    _Z_ACHIEVED - 0.003,
                )
            else:
                scene.remove_by_name("/preview/achieved")
            self.preview_md.content = preview.text_md

    def clear_preview(self) -> None:
        self.client.scene.remove_by_name("/preview/requested")
        self.client.scene.remove_by_name("/preview/achieved")

    def _on_apply(self, event: viser.GuiEvent[Any]) -> None:
        principal = self.service.registry.principal_of(event.client_id)
        if principal is None or not self.service.holds_control_safe(principal):
            self.preview_md.content = "**Not applied:** you do not hold control."
            _log.warning("viewer: Apply refused for a viewer without control")
            return
        with self.lock:
            values = validated(self._raw_values(), self.service.limits, self.values)
            self.values = values
        request = values.request(self.service.limits)
        try:
            result = self.service.run_callback(self.service.apply_prescription, principal, request)
        except Exception as exc:  # noqa: BLE001 - injected callback: shown to the user, logged
            _log.exception("viewer: apply_prescription failed")
            self.preview_md.content = f"**Not applied:** {html.escape(str(exc))}"
            return
        if result.ok:
            self.clear_preview()
            self.preview_md.content = f"**Applied.** {html.escape(result.message)}"
        else:
            self.preview_md.content = f"**Not applied:** {html.escape(result.message)}"

    def _on_hand(self, event: viser.TransformControlsEvent) -> None:
        principal = self.service.registry.principal_of(event.client_id)
        state = self.service.latest_state()
        allowed = (
            principal is not None
            and state is not None
            and state.simulated
            and self.service.holds_control_safe(principal)
        )
        if not allowed:
            _log.warning("viewer: hand target refused (no control or not simulated)")
            return
        if event.phase == "end":
            self.dragging = False
            self.service.call_hand(principal, None)
            return
        self.dragging = True
        p = self.service.clamp_hand(event.target.position)
        if p is not None:
            self.service.call_hand(principal, p)


def _ellipse_node(
    scene: viser.SceneApi,
    name: str,
    drawing: EllipseDrawing,
    color: tuple[int, int, int],
    thickness_m: float,
    z_m: float,
) -> None:
    scene.add_line_segments(
        name, polyline_segments(drawing.curve_m, z_m=z_m), color, thickness=thickness_m
    )


class _SharedScene:
    """The scene nodes every viewer sees, updated in place with only what changed."""

    def __init__(self, server: viser.ViserServer, geometry: ArmGeometry) -> None:
        s = server.scene
        ws = workspace_drawing(geometry)
        annulus = np.concatenate([polyline_segments(c, z_m=-0.01) for c in ws.annulus_m])
        s.add_line_segments("/workspace/annulus", annulus, COLOR_WORKSPACE, thickness=0.002)
        limits = np.concatenate([polyline_segments(c, z_m=-0.008) for c in ws.limit_region_m])
        s.add_line_segments("/workspace/limits", limits, COLOR_LIMITS, thickness=0.003)
        s.add_cylinder(
            "/arm/base",
            radius=0.03,
            height=0.02,
            color=COLOR_JOINT,
            wxyz=(0.7071068, 0.7071068, 0.0, 0.0),
            position=(0.0, 0.0, -0.012),
        )
        zero = np.zeros((2, 2, 3), dtype=np.float32)
        self.links = s.add_line_segments("/arm/links", zero, COLOR_LINK, thickness=0.022)
        self.fourbar = s.add_line_segments(
            "/arm/fourbar", np.zeros((3, 2, 3), dtype=np.float32), COLOR_FOURBAR, thickness=0.009
        )
        self.elbow = s.add_icosphere("/arm/elbow", radius=0.016, color=COLOR_JOINT)
        self.endpoint = s.add_icosphere("/arm/endpoint", radius=0.022, color=COLOR_JOINT)
        self.pins = s.add_icosphere("/arm/input_tip", radius=0.008, color=COLOR_FOURBAR)
        self.crank = s.add_icosphere("/arm/crank_tip", radius=0.008, color=COLOR_FOURBAR)
        r = 0.012
        cross = np.array(
            [[[-r, -r, 0.0], [r, r, 0.0]], [[-r, r, 0.0], [r, -r, 0.0]]], dtype=np.float32
        )
        self.reference = s.add_line_segments(
            "/reference", cross, (0, 0, 0), thickness=0.003, visible=False
        )
        self.requested = s.add_line_segments(
            "/ellipse/requested",
            np.zeros((1, 2, 3), dtype=np.float32),
            COLOR_REQUESTED,
            thickness=0.005,
            visible=False,
        )
        self.achieved = s.add_line_segments(
            "/ellipse/achieved",
            np.zeros((1, 2, 3), dtype=np.float32),
            COLOR_ACHIEVED,
            thickness=0.010,
            visible=False,
        )
        unit = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]], dtype=np.float32)
        self.force = s.add_arrows(
            "/force",
            unit,
            COLOR_FORCE,
            shaft_radius=0.004,
            head_radius=0.010,
            head_length=0.02,
            visible=False,
        )
        self.force_label = s.add_label("/force_label", "", visible=False, anchor="bottom-left")
        self.displacement = s.add_arrows(
            "/displacement",
            unit,
            COLOR_DISPLACEMENT,
            shaft_radius=0.0025,
            head_radius=0.007,
            head_length=0.012,
            visible=False,
        )
        self.hand = s.add_icosphere(
            "/hand", radius=0.014, color=COLOR_HAND, opacity=0.6, visible=False
        )
        self._scene_api = s
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        self.exercise_paths = s.add_line_segments(
            "/exercise/paths", empty, COLOR_PATH, thickness=0.004, visible=False
        )
        self.exercise_targets = s.add_line_segments(
            "/exercise/targets", empty, COLOR_TARGET, thickness=0.003, visible=False
        )
        self.exercise_cue: Any = None
        self.exercise_reference = s.add_icosphere(
            "/exercise/reference", radius=0.009, color=COLOR_EXERCISE_REFERENCE, visible=False
        )
        self._last: dict[str, object] = {}

    def _changed(self, key: str, value: object) -> bool:
        last = self._last.get(key)
        if isinstance(value, np.ndarray):
            same = isinstance(last, np.ndarray) and np.array_equal(last, value)
        else:
            same = last == value and last is not None
        if same:
            return False
        self._last[key] = value
        return True

    def _visible(self, key: str, handle: Any, visible: bool) -> None:
        if self._changed(key + ".visible", visible):
            handle.visible = visible

    def _position(self, key: str, handle: Any, p: np.ndarray, z: float = 0.0) -> None:
        pos = (float(p[0]), float(p[1]), z)
        if self._changed(key + ".position", pos):
            handle.position = pos

    def apply(self, scene: Scene) -> None:  # noqa: C901 - one flat update per scene element
        arm = scene.arm
        links = segments_3d(arm.links_m())
        if self._changed("links", links):
            self.links.points = links
        fourbar = segments_3d(arm.fourbar_m(), z_m=-0.004)
        if self._changed("fourbar", fourbar):
            self.fourbar.points = fourbar
        self._position("elbow", self.elbow, arm.elbow_m)
        self._position("endpoint", self.endpoint, arm.endpoint_m)
        self._position("pins", self.pins, arm.input_tip_m, -0.004)
        self._position("crank", self.crank, arm.crank_tip_m, -0.004)
        self._visible("reference", self.reference, scene.reference_m is not None)
        if scene.reference_m is not None:
            self._position("reference", self.reference, scene.reference_m, _Z_REFERENCE)
        for key, handle, drawing, z in (
            ("requested", self.requested, scene.requested, _Z_REQUESTED),
            ("achieved", self.achieved, scene.achieved, _Z_ACHIEVED),
        ):
            self._visible(key, handle, drawing is not None)
            if drawing is not None:
                pts = polyline_segments(drawing.curve_m, z_m=z)
                if self._changed(key, pts):
                    handle.points = pts
        self._visible("force", self.force, scene.force is not None)
        self._visible("force_label", self.force_label, scene.force is not None)
        if scene.force is not None:
            pts = np.array(
                [[[*scene.force.start_m, _Z_ARROWS], [*scene.force.end_m, _Z_ARROWS]]],
                dtype=np.float32,
            )
            if self._changed("force", pts):
                self.force.points = pts
            self._position("force_label", self.force_label, scene.force.end_m, _Z_ARROWS)
            if self._changed("force_label.text", scene.force.label):
                self.force_label.text = "F " + scene.force.label
        self._visible("displacement", self.displacement, scene.displacement is not None)
        if scene.displacement is not None:
            d = scene.displacement
            pts = np.array([[[*d.start_m, _Z_ARROWS], [*d.end_m, _Z_ARROWS]]], dtype=np.float32)
            if self._changed("displacement", pts):
                self.displacement.points = pts
        self._visible("hand", self.hand, scene.hand_target_m is not None)
        if scene.hand_target_m is not None:
            self._position("hand", self.hand, scene.hand_target_m, _Z_ARROWS)
        self.apply_exercise(scene.exercise)

    def _segments_node(
        self, key: str, handle: Any, segments: np.ndarray, color: tuple[int, int, int]
    ) -> Any:
        """Set a line-segments node's points; a new count of segments re-adds the node (same
        name, so it replaces the old one in the same atomic frame) with matching colours."""
        if not self._changed(key, segments):
            return handle
        if handle.points.shape == segments.shape:
            handle.points = segments
            return handle
        return self._scene_api.add_line_segments(
            handle.name, segments, color, thickness=handle.thickness, visible=handle.visible
        )

    def apply_exercise(self, ex: ExerciseDrawing | None) -> None:
        """The exercise's path, target rings, cue disc and moving reference point."""
        has_paths = ex is not None and len(ex.paths_m) > 0
        has_targets = ex is not None and ex.targets_m.shape[0] > 0
        if ex is not None and has_paths:
            paths = np.concatenate([polyline_segments(p, z_m=_Z_PATH) for p in ex.paths_m])
            self.exercise_paths = self._segments_node(
                "exercise.paths", self.exercise_paths, paths, COLOR_PATH
            )
        if ex is not None and has_targets:
            rings = np.concatenate(
                [polyline_segments(r, z_m=_Z_TARGETS) for r in ex.target_rings_m]
            )
            self.exercise_targets = self._segments_node(
                "exercise.targets", self.exercise_targets, rings, COLOR_TARGET
            )
        self._visible("exercise.paths", self.exercise_paths, has_paths)
        self._visible("exercise.targets", self.exercise_targets, has_targets)
        cue = None if ex is None else ex.cue_m
        if ex is not None and cue is not None:
            radius_changed = self._changed("exercise.cue.radius", ex.target_radius_m)
            if self.exercise_cue is None or radius_changed:
                # A ring about the node's origin; the node's position follows the cue.
                r = ex.target_radius_m + _CUE_RING_EXTRA_M
                t = np.linspace(0.0, 2.0 * math.pi, 49)
                ring = np.stack((r * np.cos(t), r * np.sin(t)), axis=-1)
                self.exercise_cue = self._scene_api.add_line_segments(
                    "/exercise/cue",
                    polyline_segments(ring),
                    COLOR_CUE,
                    thickness=0.005,
                    position=(float(cue[0]), float(cue[1]), _Z_CUE),
                )
                self._last["exercise.cue.visible"] = True
                self._last["exercise.cue.position"] = (float(cue[0]), float(cue[1]), _Z_CUE)
            self._position("exercise.cue", self.exercise_cue, cue, _Z_CUE)
        if self.exercise_cue is not None:
            self._visible("exercise.cue", self.exercise_cue, cue is not None)
        self._visible("exercise.reference", self.exercise_reference, ex is not None)
        if ex is not None:
            self._position(
                "exercise.reference", self.exercise_reference, ex.reference_m, _Z_EXERCISE_REFERENCE
            )


class ViewerService:
    """The live 3D view: a loopback viser server, its render thread and its controls.

    Args:
        geometry: the arm.
        get_state: latest state (called from the render thread at ``frame_rate_hz``).
        apply_prescription: commits a prescription (see :data:`ApplyPrescription`).
        estop: triggers the software e-stop (see :data:`EStop`).
        holds_control: whether a principal holds the control lease.
        set_hand_target: simulation only; None disables the draggable hand.
        registry: connection -> principal map shared with the proxy (one is made if omitted).
        motors / caps: limits used by the preview (the service's own caps apply on Apply).
        limits: ranges of the controls.
        frame_rate_hz: scene update rate, 30 ... 60.
        plot_rate_hz: plot update rate, 10 ... 20.
        label: the panel's title.
    """

    def __init__(
        self,
        *,
        geometry: ArmGeometry,
        get_state: GetState,
        apply_prescription: ApplyPrescription,
        estop: EStop,
        holds_control: HoldsControl,
        set_hand_target: SetHandTarget | None = None,
        registry: ConnectionRegistry | None = None,
        motors: tuple[MotorLimits, MotorLimits] = (AK70_10, AK70_10),
        caps: ClinicCaps | None = None,
        limits: ControlLimits | None = None,
        frame_rate_hz: float = 40.0,
        plot_rate_hz: float = 15.0,
        label: str = "Rehab arm — live view (research use only, not a medical device)",
    ) -> None:
        if not 30.0 <= frame_rate_hz <= 60.0:
            raise ValueError(f"frame_rate_hz must be within 30 ... 60, got {frame_rate_hz}")
        if not 10.0 <= plot_rate_hz <= 20.0:
            raise ValueError(f"plot_rate_hz must be within 10 ... 20, got {plot_rate_hz}")
        self.geometry = geometry
        self.get_state = get_state
        self.apply_prescription = apply_prescription
        self.estop = estop
        self.holds_control = holds_control
        self.set_hand_target = set_hand_target
        self.registry = registry if registry is not None else ConnectionRegistry()
        self.motors = motors
        self.caps = caps if caps is not None else ClinicCaps()
        self.limits = (
            limits if limits is not None else ControlLimits(k_max_n_per_m=self.caps.k_max_n_per_m)
        )
        self.frame_period_s = 1.0 / frame_rate_hz
        self.plot_period_s = 1.0 / plot_rate_hz
        self.label = label
        self.stats = ViewerStats()
        self._server: viser.ViserServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._panels: dict[int, _ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self._latest: ViewerState | None = None
        self._history = PlotHistory()

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def port(self) -> int | None:
        """The loopback port viser listens on (None before :meth:`start`)."""
        return None if self._server is None else self._server.get_port()

    def start(self) -> None:
        """Start viser on 127.0.0.1 (free port) and the render thread. Call from the lifespan."""
        if self._server is not None:
            raise RuntimeError("the viewer is already started")
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:
            self._loop = None
        server = viser.ViserServer(host="127.0.0.1", port=0, label=self.label, verbose=False)
        self._server = server
        self._disable_share(server)
        self._guard_connections(server)
        self._build_shared_gui(server)
        self._scene = _SharedScene(server, self.geometry)
        server.on_client_connect(self._on_client_connect)
        server.on_client_disconnect(self._on_client_disconnect)
        self._stop.clear()
        self._thread = threading.Thread(target=self._render_loop, name="viewer-render", daemon=True)
        self._thread.start()
        _log.info("viewer: viser on 127.0.0.1:%d (loopback only)", server.get_port())

    def stop(self) -> None:
        """Stop the render thread and viser (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    # -- hardening ---------------------------------------------------------------------------
    @staticmethod
    def _disable_share(server: viser.ViserServer) -> None:
        """Hide the share button and refuse share requests server-side.

        viser answers a client's ``ShareUrlRequest`` by opening a public tunnel
        (``request_share_url``, registered on the websocket server in ``ViserServer.__init__``).
        Both handlers are removed and the method is replaced on the instance; the proxy also
        drops those messages before they reach viser.
        """
        # A narrow panel docked to the right edge, where viser lets the user fold it away
        # (issue 16: it floated over a third of the view).
        server.gui.configure_theme(
            control_width="small",
            show_share_button=False,
            show_logo=False,
            brand_color=COLOR_REQUESTED,
        )
        server.gui.main_panel.dock_right()
        ws = server._websock_server
        for message_cls in (viser_messages.ShareUrlRequest, viser_messages.ShareUrlDisconnect):
            if message_cls in ws._incoming_handlers:
                ws.unregister_handler(message_cls)
        setattr(server, "request_share_url", _refuse_share)  # noqa: B010 (instance override)

    def _guard_connections(self, server: viser.ViserServer) -> None:
        """Bind each upstream connection to its principal; close unknown ones with 1008."""
        ws = server._websock_server

        async def on_connect(conn: WebsockClientConnection) -> None:
            live = ws._live_connections.get(conn.client_id)
            request = None if live is None else live.request
            token = None if request is None else request.headers.get(TOKEN_HEADER)
            if self.registry.bind(token, conn.client_id) is None and live is not None:
                _log.warning("viewer: refused a loopback connection without a live token")
                await live.close(1008, "not authenticated")

        async def on_disconnect(conn: WebsockClientConnection) -> None:
            self.registry.unbind(conn.client_id)

        ws.on_client_connect(on_connect)
        ws.on_client_disconnect(on_disconnect)

    # -- GUI ---------------------------------------------------------------------------------
    def _build_shared_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        self._banner = gui.add_html(
            self._banner_html(BannerLevel.INFO, "Waiting for the arm…"), order=0
        )
        self._estop = gui.add_button(
            "E-STOP — stop the arm",
            color="red",
            icon=viser.Icon.HAND_STOP,
            order=1,
            hint="Software e-stop: the arm goes to its safe state. The hardware e-stop is "
            "independent of all software.",
        )
        self._estop.on_click(self._on_estop)
        self._legend = gui.add_markdown("", order=2)
        with gui.add_folder("Live plots", order=20):
            s_mm, ideal, live = self._history.force_displacement(None)
            self._plot_fd = gui.add_uplot(
                (s_mm, live, ideal),
                (
                    viser.uplot.Series(label="displacement (mm)"),
                    viser.uplot.Series(
                        label="live (N)",
                        stroke="#f57d0a",
                        width=0,
                        points=viser.uplot.Series_Points(show=True, size=5),
                    ),
                    # Drawn last, so the requested line stays visible over the live points.
                    viser.uplot.Series(label="requested K·s (N)", stroke="#195fe6", width=2),
                ),
                title="Force vs displacement along the prescription's axis",
                scales={"x": viser.uplot.Scale(time=False)},
                aspect=1.6,
            )
            t, fa, fx, fy = self._history.time_series()
            self._plot_ft = gui.add_uplot(
                (t, fa, fx, fy),
                (
                    viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="F along axis (N)", stroke="#149646", width=2),
                    viser.uplot.Series(label="F_x (N)", stroke="#868e96", width=1),
                    viser.uplot.Series(label="F_y (N)", stroke="#adb5bd", width=1),
                ),
                title="Force over time",
                scales={"x": viser.uplot.Scale(time=False)},
                aspect=1.6,
            )
        server.initial_camera.up = (0.0, 1.0, 0.0)
        server.scene.set_up_direction("+y")
        server.initial_camera.position = (0.19, 0.15, 0.82)
        server.initial_camera.look_at = (0.19, 0.15, 0.0)

    @staticmethod
    def _banner_html(level: BannerLevel, text: str) -> str:
        bg, fg = BANNER_COLORS[level]
        return (
            f'<div style="background:{bg};color:{fg};padding:8px 10px;border-radius:6px;'
            f'font-weight:600;font-size:0.95em">{html.escape(text)}</div>'
        )

    def _on_client_connect(self, client: viser.ClientHandle) -> None:
        principal = self.registry.principal_of(client.client_id)
        if principal is None:
            return  # closed by _guard_connections
        # Atomic: the browser receives the controls only once their callbacks are attached.
        with client.atomic():
            panel = _ClientPanel(self, client, principal)
        with self._panels_lock:
            self._panels[client.client_id] = panel
        panel.refresh(self._latest)

    def _on_client_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            panel = self._panels.pop(client.client_id, None)
        if panel is not None and panel.hand is not None:
            self.call_hand(panel.principal, None)

    def _on_estop(self, event: viser.GuiEvent[Any]) -> None:
        principal = self.registry.principal_of(event.client_id)
        if principal is None:
            _log.warning("viewer: e-stop from an unbound connection ignored")
            return
        try:
            self.run_callback(self.estop, principal)
        except Exception:  # noqa: BLE001 - injected callback: the user is told it failed
            _log.exception("viewer: the e-stop callback failed")
            if event.client is not None:
                event.client.add_notification(
                    "E-stop FAILED",
                    "Use the hardware e-stop now.",
                    color="red",
                    auto_close_seconds=None,
                )

    # -- helpers for the panels --------------------------------------------------------------
    def latest_state(self) -> ViewerState | None:
        """The state the render thread last drew."""
        return self._latest

    def geometry_endpoint(self, state: ViewerState) -> np.ndarray:
        from hardware.arm import forward_kinematics

        return forward_kinematics(self.geometry, state.q_rad)

    def holds_control_safe(self, principal: object) -> bool:
        try:
            return bool(self.holds_control(principal))
        except Exception:  # noqa: BLE001 - injected callback: failure means view-only
            _log.exception("viewer: holds_control failed; treating as view-only")
            return False

    def clamp_hand(self, position: object) -> tuple[float, float] | None:
        """A hand position from the browser, validated: finite, inside the annulus; else None."""
        try:
            x, y = float(position[0]), float(position[1])  # type: ignore[index]
        except (TypeError, ValueError, IndexError):
            return None
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        r = math.hypot(x, y)
        r_lo, r_hi = self.geometry.r_min_m, self.geometry.r_max_m
        if r < 1e-9:
            return None
        scale = min(max(r, r_lo * 1.001), r_hi * 0.999) / r
        return (x * scale, y * scale)

    def call_hand(self, principal: object, p: tuple[float, float] | None) -> None:
        if self.set_hand_target is None:
            return
        try:
            self.run_callback(self.set_hand_target, principal, p)
        except Exception:  # noqa: BLE001 - injected callback: log and go on
            _log.exception("viewer: set_hand_target failed")

    def run_callback(self, fn: Callable[..., T | Awaitable[T]], *args: object) -> T:
        """Call an injected callback; an awaitable result runs on the service's event loop."""
        result = fn(*args)
        if inspect.isawaitable(result):
            if self._loop is None:
                raise RuntimeError("an async callback needs start() to be called inside a loop")

            async def _await() -> T:
                return await result

            return asyncio.run_coroutine_threadsafe(_await(), self._loop).result(
                _CALLBACK_TIMEOUT_S
            )
        return result

    # -- render loop -------------------------------------------------------------------------
    def _render_loop(self) -> None:  # noqa: C901 - one loop, one guarded step per periodic job
        next_due = time.monotonic()
        next_plot = next_due
        next_refresh = next_due
        last_axis: tuple[float, ...] | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                state = self.get_state()
            except Exception:  # noqa: BLE001 - render thread: log and go on
                _log.exception("viewer: get_state failed")
                state = None
            # A failed frame is logged and the next one is drawn: the render thread must never
            # die silently and leave a frozen picture on the therapist's screen.
            if state is not None and state is not self._latest:
                try:
                    self._draw(state)
                    axis = tuple(axis_of(state).tolist())
                    if axis != last_axis:
                        self._history.clear()
                        last_axis = axis
                    self._history.add(self.geometry, state)
                except Exception:  # noqa: BLE001 - render thread: log and go on
                    self.stats.failed_frames += 1
                    _log.exception("viewer: drawing a frame failed (continuing)")
            if now >= next_plot:
                try:
                    self._update_plots()
                except Exception:  # noqa: BLE001 - render thread: log and go on
                    self.stats.failed_frames += 1
                    _log.exception("viewer: updating the plots failed (continuing)")
                next_plot += self.plot_period_s
                next_plot = max(next_plot, now)
            if now >= next_refresh:
                with self._panels_lock:
                    panels = list(self._panels.values())
                for panel in panels:
                    try:
                        panel.refresh(self._latest)
                    except Exception:  # noqa: BLE001 - render thread: log and go on
                        _log.exception("viewer: refreshing a client's controls failed")
                next_refresh = now + _CONTROL_REFRESH_S
            next_due += self.frame_period_s
            delay = next_due - time.monotonic()
            if delay < -self.frame_period_s:
                self.stats.overruns += 1
                next_due = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def _draw(self, state: ViewerState) -> None:
        t0 = time.perf_counter()
        scene = build_scene(self.geometry, state)
        server = self._server
        if server is None:
            return
        with server.atomic():
            self._scene.apply(scene)
            banner = self._banner_html(scene.banner.level, scene.banner.text)
            if self._banner.content != banner:
                self._banner.content = banner
            if self._legend.content != scene.legend_md:
                self._legend.content = scene.legend_md
        self._latest = state
        self.stats.frames += 1
        if len(self.stats.frame_time_s) < 100_000:
            self.stats.frame_time_s.append(time.perf_counter() - t0)

    def _update_plots(self) -> None:
        state = self._latest
        if state is None:
            return
        k_along = None
        if state.k_target_n_per_m is not None:
            u = axis_of(state)
            k_along = float(u @ state.k_target_n_per_m @ u)
        s_mm, ideal, live = self._history.force_displacement(k_along)
        t, fa, fx, fy = self._history.time_series()
        server = self._server
        if server is None:
            return
        with server.atomic():
            self._plot_fd.data = (s_mm, live, ideal)
            self._plot_ft.data = (t, fa, fx, fy)
        self.stats.plot_updates += 1
