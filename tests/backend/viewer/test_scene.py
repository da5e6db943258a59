"""The scene model: positions equal forward kinematics, ellipses equal the mapper's numbers."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.stiffness import Method, ellipse_of, map_stiffness, stiffness_from_ellipse
from backend.viewer.controls import ControlLimits, ControlValues, validated, values_from_state
from backend.viewer.plots import PlotHistory
from backend.viewer.preview import preview_prescription
from backend.viewer.proxy import allowed_client_message
from backend.viewer.scene import (
    ELLIPSE_M_PER_N_PER_M,
    ELLIPSE_MAX_RADIUS_M,
    FORCE_M_PER_N,
    BannerLevel,
    build_scene,
    ellipse_drawing,
    workspace_drawing,
)
from backend.viewer.state import PrescriptionRequest, SessionState, ViewerState
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import forward_kinematics, within_joint_limits

Q0 = np.radians([30.0, 30.0])
angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _state(**kw: object) -> ViewerState:
    base: dict[str, object] = {"t_monotonic_s": 1.0, "q_rad": Q0}
    base.update(kw)
    return ViewerState(**base)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(angles, angles)
def test_arm_positions_equal_forward_kinematics(t1: float, t2: float) -> None:
    q = np.array([t1, t2])
    arm = build_scene(G, _state(q_rad=q)).arm
    np.testing.assert_allclose(arm.endpoint_m, forward_kinematics(G, q), atol=1e-12)
    np.testing.assert_allclose(arm.elbow_m, G.l1_m * np.array([math.cos(t1), math.sin(t1)]))
    np.testing.assert_allclose(np.linalg.norm(arm.endpoint_m - arm.elbow_m), G.l2_m)
    # Parallelogram O-E-C-A: the coupler A->C equals link 1, the crank E->C the input link O->A.
    np.testing.assert_allclose(arm.crank_tip_m - arm.input_tip_m, arm.elbow_m, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(arm.input_tip_m), G.input_link_m)
    # The input link keeps its 18 deg offset from -Y relative to link 2 for every pose:
    # the angle between link 2 and the crank is 180 deg + offset.
    link2 = arm.endpoint_m - arm.elbow_m
    crank = arm.crank_tip_m - arm.elbow_m
    cross = float(link2[0] * crank[1] - link2[1] * crank[0])
    rel = math.atan2(cross, float(link2 @ crank))
    assert rel == pytest.approx(math.pi + G.fourbar_offset_rad - 2 * math.pi, abs=1e-9)
    links = arm.links_m()
    assert links.shape == (2, 2, 2)
    assert arm.fourbar_m().shape == (3, 2, 2)


def test_zero_pose_input_link_is_18_degrees_from_minus_y() -> None:
    arm = build_scene(G, _state(q_rad=np.zeros(2))).arm
    a = arm.input_tip_m / np.linalg.norm(arm.input_tip_m)
    assert math.degrees(math.acos(float(a @ np.array([0.0, -1.0])))) == pytest.approx(18.0)
    assert a[0] > 0.0  # rotated counter-clockwise from -Y, towards +X (documented assumption)


@pytest.mark.parametrize("method", list(Method))
def test_ellipses_equal_the_mappers_numbers(method: Method) -> None:
    k = stiffness_from_ellipse(2000.0, 700.0, math.radians(25.0))
    d = np.array([0.03, 0.0])
    result = map_stiffness(G, Q0, k, d, method)
    state = _state(
        q0_rad=Q0,
        k_target_n_per_m=k,
        k_achieved_n_per_m=result.k_achieved_n_per_m,
        method=method,
        d_m=d,
    )
    scene = build_scene(G, state)
    assert scene.reference_m is not None
    assert scene.requested
    assert scene.achieved
    np.testing.assert_allclose(scene.reference_m, result.p0_m)
    for drawing, expected in (
        (scene.requested, result.requested_ellipse),
        (scene.achieved, result.achieved_ellipse),
    ):
        assert expected is not None
        assert drawing.ellipse == expected
        lengths = np.linalg.norm(drawing.semi_axes_m, axis=1) / ELLIPSE_M_PER_N_PER_M
        np.testing.assert_allclose(
            lengths, [abs(expected.k_major_n_per_m), abs(expected.k_minor_n_per_m)], rtol=1e-12
        )
        major = drawing.semi_axes_m[0] / np.linalg.norm(drawing.semi_axes_m[0])
        assert math.atan2(major[1], major[0]) == pytest.approx(expected.angle_rad)
        # Every outline point lies on the ellipse x^T A x = 1 with semi-axes as drawn.
        rel = drawing.curve_m - result.p0_m
        basis = drawing.semi_axes_m / np.linalg.norm(drawing.semi_axes_m, axis=1)[:, None]
        coords = rel @ basis.T / np.linalg.norm(drawing.semi_axes_m, axis=1)
        np.testing.assert_allclose(np.sum(coords**2, axis=1), 1.0, atol=1e-9)
        assert f"{expected.k_major_n_per_m:.0f}" in scene.legend_md
        assert not re.search(r"\d,\d", scene.legend_md)  # "1200 N/m", as on the page
    assert (scene.displacement is not None) == (method is not Method.HYBRID)
    if scene.displacement is not None:
        np.testing.assert_allclose(scene.displacement.end_m - scene.displacement.start_m, d)


def test_off_scale_and_indefinite_ellipses_are_flagged_not_hidden() -> None:
    big = ellipse_drawing(np.diag([1e5, 500.0]), np.zeros(2))
    assert big.off_scale
    assert np.linalg.norm(big.semi_axes_m[0]) == ELLIPSE_MAX_RADIUS_M
    bad = ellipse_drawing(np.array([[1000.0, 0.0], [0.0, -200.0]]), np.zeros(2))
    assert bad.indefinite
    assert bad.ellipse == ellipse_of(np.array([[1000.0, 0], [0, -200.0]]))


def test_force_arrow_scale_and_label() -> None:
    f = np.array([10.0, -5.0])
    scene = build_scene(G, _state(force_n=f, force_source="measured"))
    assert scene.force is not None
    np.testing.assert_allclose(scene.force.end_m - scene.force.start_m, FORCE_M_PER_N * f)
    np.testing.assert_allclose(scene.force.start_m, forward_kinematics(G, Q0))
    assert "measured" in scene.force.label
    assert "11.2 N" in scene.force.label
    assert build_scene(G, _state(force_n=np.zeros(2))).force is None


@pytest.mark.parametrize(
    ("session", "alarms", "level"),
    [
        (SessionState.NO_SESSION, (), BannerLevel.INFO),
        (SessionState.ARMED, (), BannerLevel.ACTIVE),
        (SessionState.ARMED, ("over-temperature motor 1",), BannerLevel.ALARM),
        (SessionState.ESTOPPED, (), BannerLevel.ALARM),
        (SessionState.FAULT, (), BannerLevel.ALARM),
    ],
)
def test_banner(session: SessionState, alarms: tuple[str, ...], level: BannerLevel) -> None:
    banner = build_scene(G, _state(session_state=session, alarms=alarms)).banner
    assert banner.level is level
    assert all(a in banner.text for a in alarms)


def test_workspace_outline_lies_in_the_reachable_limited_region() -> None:
    ws = workspace_drawing(G)
    np.testing.assert_allclose(np.linalg.norm(ws.annulus_m[0], axis=1), G.r_min_m)
    np.testing.assert_allclose(np.linalg.norm(ws.annulus_m[1], axis=1), G.r_max_m)
    pts = np.concatenate(ws.limit_region_m)
    r = np.linalg.norm(pts, axis=1)
    assert np.all(r <= G.r_max_m + 1e-12)
    assert np.all(r >= G.r_min_m - 1e-12)
    # Sampled grid inside the limits: every FK point is within the outline's bounding box.
    g = np.stack(np.meshgrid(np.linspace(*G.q_min_rad, 30), np.linspace(*G.q_max_rad, 30)), -1)
    q = g.reshape(-1, 2)
    q = q[within_joint_limits(G, q)]
    p = forward_kinematics(G, q)
    assert np.all(p.min(axis=0) >= pts.min(axis=0) - 1e-9)
    assert np.all(p.max(axis=0) <= pts.max(axis=0) + 1e-9)


def test_state_rejects_non_finite_values() -> None:
    with pytest.raises(ValueError, match="q_rad must hold two finite numbers"):
        _state(q_rad=np.array([math.nan, 0.0]))
    with pytest.raises(ValueError, match="k_target_n_per_m must be a finite 2x2 matrix"):
        _state(k_target_n_per_m=np.full((2, 2), math.inf))


def test_controls_clamp_and_validate() -> None:
    limits = ControlLimits()
    last = ControlValues()
    v = validated(
        {"k1": 1e9, "k2": math.nan, "angle": -1e3, "method": "turbo", "axis": "+y"}, limits, last
    )
    assert (v.k1_n_per_m, v.k2_n_per_m, v.angle_deg) == (5000.0, last.k2_n_per_m, -90.0)
    assert (v.method, v.axis) == (last.method, "+y")
    assert validated({"k1": True}, limits, last).k1_n_per_m == last.k1_n_per_m  # no bool
    back = values_from_state(np.diag([1500.0, 800.0]), Method.SECANT, np.array([0.0, 0.03]), limits)
    assert (back.k1_n_per_m, back.k2_n_per_m, back.angle_deg) == (1500.0, 800.0, 0.0)
    assert (back.method, back.axis) == ("secant", "+y")
    swapped = values_from_state(np.diag([800.0, 1500.0]), None, None, limits)
    assert (swapped.k1_n_per_m, swapped.k2_n_per_m) == (800.0, 1500.0)
    assert swapped.angle_deg == pytest.approx(0.0)


def test_preview_uses_the_mapper() -> None:
    req = PrescriptionRequest(
        k1_n_per_m=1500.0, k2_n_per_m=800.0, angle_rad=0.0, method=Method.PAPER, d_m=(0.03, 0.0)
    )
    preview = preview_prescription(G, Q0, req)
    result = map_stiffness(G, Q0, req.k_n_per_m(), np.array(req.d_m), Method.PAPER)
    assert preview.achieved is not None
    assert preview.achieved.ellipse == result.achieved_ellipse
    assert preview.feasible == result.feasible
    singular = preview_prescription(G, np.radians([90.0, 0.0]), req)
    assert singular.achieved is None
    assert "cannot map" in singular.text_md


def test_plot_history() -> None:
    h = PlotHistory(window_s=1.0)
    for i in range(40):
        q = Q0 + np.array([0.001 * i, 0.0])
        h.add(
            G,
            _state(
                t_monotonic_s=i * 0.05,
                q_rad=q,
                q0_rad=Q0,
                force_n=[i * 1.0, 0.0],
                d_m=np.array([0.03, 0.0]),
            ),
        )
    t, fa, fx, _ = h.time_series()
    assert t[-1] == 0.0
    assert t[0] >= -1.0
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(fa, fx)
    s_mm, ideal, live = h.force_displacement(1000.0)
    assert np.all(np.diff(s_mm) >= 0)
    assert np.all(np.isfinite(live))
    np.testing.assert_allclose(ideal, 1000.0 * s_mm / 1e3)


def test_proxy_message_filter() -> None:
    import msgspec

    def enc(m: object) -> bytes:
        return msgspec.msgpack.encode(m)

    assert allowed_client_message(
        enc({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": 1.0}})
    )
    assert not allowed_client_message(
        enc({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"disabled": False}})
    )
    assert not allowed_client_message(
        enc({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": 1, "max": 9}})
    )
    for kind in (
        "ShareUrlRequest",
        "ShareUrlDisconnect",
        "FileTransferStartUpload",
        "CommandTriggerMessage",
    ):
        assert not allowed_client_message(enc({"type": kind}))
    assert not allowed_client_message(b"\xc1garbage")
    assert not allowed_client_message(enc([1, 2]))
    assert not allowed_client_message(enc({"type": "ViewerCameraMessage", "x": "a" * 20000}))
