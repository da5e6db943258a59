"""The exercise in the 3D view: drawn targets and paths equal the exercise's geometry, the
moving reference and the cue equal the control process's status, the banner and legend say the
progress, and every frame's scene updates go out in one atomic group."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import numpy as np
import pytest

from backend.app.viewer import ExerciseGeometryCache
from backend.control.messages import ExerciseStatus
from backend.exercises import (
    ExerciseKind,
    ExerciseMode,
    ExerciseSpec,
    PathShape,
    exercise_geometry,
)
from backend.viewer import ViewerService
from backend.viewer.scene import (
    TARGET_MIN_RADIUS_M,
    TARGET_SAMPLES,
    build_scene,
    exercise_progress_text,
)
from backend.viewer.state import ApplyResult, ExerciseView, SessionState, ViewerState
from hardware.arm import DEFAULT_GEOMETRY as G

Q0 = np.radians([30.0, 30.0])
CENTRE = (0.10, 0.30)
REACH = ExerciseSpec(
    kind=ExerciseKind.REACH,
    mode=ExerciseMode.ASSIST_AS_NEEDED,
    centre_m=CENTRE,
    n_targets=4,
    distance_m=0.06,
)
CIRCLE = ExerciseSpec(
    kind=ExerciseKind.TRACE,
    mode=ExerciseMode.PASSIVE,
    centre_m=CENTRE,
    path=PathShape.CIRCLE,
    size_m=0.05,
)


def _status(spec: ExerciseSpec = REACH, **kw: object) -> ExerciseStatus:
    base: dict[str, object] = {
        "spec": spec,
        "elapsed_s": 7.5,
        "duration_s": 20.0,
        "p_ref_m": (0.13, 0.31),
        "p_cue_m": (0.10, 0.36),
        "k_scale": 0.8,
        "assistance_k_scale": 0.7,
        "mean_k_scale": 0.85,
        "assisted": True,
        "trial_index": 2,
        "n_trials": 8,
        "trials_ended": 2,
        "trials_succeeded": 1,
        "finished": False,
        "virtual_patient": True,
    }
    base.update(kw)
    return ExerciseStatus(**base)  # type: ignore[arg-type]


def _state(exercise: ExerciseView | None, t_s: float = 1.0) -> ViewerState:
    return ViewerState(
        t_monotonic_s=t_s, q_rad=Q0, session_state=SessionState.ARMED, exercise=exercise
    )


@pytest.mark.parametrize("spec", [REACH, CIRCLE])
def test_drawn_targets_and_paths_equal_the_exercise_geometry(spec: ExerciseSpec) -> None:
    geo = exercise_geometry(spec.build(lambda x, y: True))
    view = ExerciseGeometryCache().view(_status(spec))
    drawing = build_scene(G, _state(view)).exercise
    assert drawing is not None
    np.testing.assert_array_equal(drawing.targets_m, np.array(geo["targets_m"]))
    expected_paths = geo["paths_m"]
    assert isinstance(expected_paths, list)
    assert len(drawing.paths_m) == len(expected_paths)
    for drawn, expected in zip(drawing.paths_m, expected_paths, strict=True):
        np.testing.assert_array_equal(drawn, np.array(expected))
    # Each ring lies at the target radius about its target; radius = the reach tolerance.
    radius = max(spec.reach_tolerance_m, TARGET_MIN_RADIUS_M)
    assert drawing.target_radius_m == radius
    assert drawing.target_rings_m.shape == (len(geo["targets_m"]), TARGET_SAMPLES + 1, 2)  # type: ignore[arg-type]
    rel = drawing.target_rings_m - drawing.targets_m[:, None, :]
    np.testing.assert_allclose(np.hypot(rel[..., 0], rel[..., 1]), radius, rtol=1e-12)


def test_reference_and_cue_equal_the_status() -> None:
    status = _status()
    drawing = build_scene(G, _state(ExerciseGeometryCache().view(status))).exercise
    assert drawing is not None
    assert drawing.cue_m is not None
    np.testing.assert_array_equal(drawing.reference_m, status.p_ref_m)
    np.testing.assert_array_equal(drawing.cue_m, status.p_cue_m)
    # The cue sits on target 1 (0.10, 0.36): that one is highlighted.
    assert drawing.cue_index == 1
    between = build_scene(G, _state(ExerciseGeometryCache().view(_status(p_cue_m=None))))
    assert between.exercise is not None
    assert between.exercise.cue_m is None
    assert between.exercise.cue_index is None


def test_banner_and_legend_say_the_progress() -> None:
    scene = build_scene(G, _state(ExerciseGeometryCache().view(_status())))
    for text in (scene.banner.text, scene.legend_md):
        assert "Reaching (assist-as-needed)" in text
        assert "trial 3 of 8" in text
        assert "stiffness 80 %" in text
        assert "assisted now" in text
    assert "virtual patient" in scene.legend_md
    assert "level 0.70" in scene.legend_md
    assert "mean 0.85" in scene.legend_md
    done = ExerciseGeometryCache().view(
        _status(finished=True, trial_index=None, trials_ended=8, trials_succeeded=6, assisted=False)
    )
    assert done is not None
    text = exercise_progress_text(done)
    assert "finished: 6 of 8 trials succeeded" in text
    assert "assisted now" not in text
    assert build_scene(G, _state(done)).exercise.cue_m is None  # type: ignore[union-attr]
    assert "Exercise" not in build_scene(G, _state(None)).legend_md


def test_geometry_is_built_once_per_spec() -> None:
    cache = ExerciseGeometryCache()
    a = cache.get(REACH)
    assert cache.get(REACH) is a
    assert cache.get(CIRCLE) is not a


def test_a_non_finite_status_is_not_drawn() -> None:
    view = ExerciseGeometryCache().view(_status())
    assert view is not None
    assert view.kind is ExerciseKind.REACH
    assert view.mode is ExerciseMode.ASSIST_AS_NEEDED
    # the frame goes on without the exercise (the view must never freeze on a bad value)
    assert ExerciseGeometryCache().view(_status(p_ref_m=(math.nan, 0.3))) is None
    assert ExerciseGeometryCache().view(_status(k_scale=math.inf)) is None
    with pytest.raises(ValueError, match="p_ref_m must hold two finite numbers"):
        dataclasses.replace(view, p_ref_m=np.array([math.nan, 0.0]))


@pytest.fixture
def service() -> Iterator[ViewerService]:
    svc = ViewerService(
        geometry=G,
        get_state=lambda: None,  # frames are drawn by the test
        apply_prescription=lambda _p, _r: ApplyResult(False, "test"),
        estop=lambda _p: None,
        holds_control=lambda _p: False,
    )
    svc.start()
    try:
        yield svc
    finally:
        svc.stop()


def test_every_exercise_update_of_a_frame_is_atomic(
    service: ViewerService, monkeypatch: pytest.MonkeyPatch
) -> None:
    server = service._server
    assert server is not None
    ws = server._websock_server
    buffer = ws.get_message_buffer()
    sent: list[tuple[str, str, int]] = []
    real = ws.queue_message

    def spy(message: object) -> None:
        name = str(getattr(message, "name", ""))
        sent.append((type(message).__name__, name, buffer.atomic_counter))
        real(message)  # type: ignore[arg-type]

    monkeypatch.setattr(ws, "queue_message", spy)
    cache = ExerciseGeometryCache()
    frames = [
        cache.view(_status()),
        cache.view(_status(p_ref_m=(0.12, 0.33), assisted=False)),
        cache.view(_status(CIRCLE, p_cue_m=(0.15, 0.30), trial_index=0)),  # new geometry
        cache.view(_status(CIRCLE, p_cue_m=None, trial_index=None)),
        None,  # the exercise is gone
    ]
    for i, view in enumerate(frames):
        service._draw(_state(view, t_s=1.0 + i))
    exercise = [m for m in sent if "/exercise" in m[1]]
    assert exercise, sent
    assert all(depth > 0 for _, _, depth in sent), [m for m in sent if m[2] == 0]
    names = {name for _, name, _ in exercise}
    assert {"/exercise/paths", "/exercise/targets", "/exercise/cue", "/exercise/reference"} <= names
    # The reference point moved with the status: its last position equals the last p_ref.
    ref = service._scene.exercise_reference
    assert ref.visible is False  # hidden once the exercise is gone
    np.testing.assert_allclose(ref.position[:2], (0.13, 0.31), atol=1e-6)
    # The drawn path points are the circle's geometry (the node re-added with the new count).
    geo = exercise_geometry(CIRCLE.build(lambda x, y: True))
    circle = np.array(geo["paths_m"][0])  # type: ignore[index]
    pts = service._scene.exercise_paths.points
    assert pts.shape == (len(circle) - 1, 2, 3)
    np.testing.assert_allclose(pts[:, 0, :2], circle[:-1], atol=1e-6)
