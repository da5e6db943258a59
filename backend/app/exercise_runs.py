"""Exercise runs in the service: the spec from a request, the workspace check the service
validates it with, and the JSON forms stored and shown (layer: backend app).

The service builds the same :class:`backend.exercises.Exercise` the control process will build
(``ExerciseSpec.build`` is deterministic) against the patient's workspace: every path point
must be reachable on the elbow branch of the prescription's reference pose, inside the arm's
joint limits and the patient's (``q_min_rad`` / ``q_max_rad``), and at least the clinic's
singularity margin away from a singular pose. The control process checks again with its own
walls; the service's check only gives the therapist the reason before anything is sent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.app.db.models import Patient
from backend.app.schemas.exercises import ExerciseCreate, VirtualPatientIn
from backend.app.settings import Settings
from backend.exercises import (
    Exercise,
    ExerciseKind,
    ExerciseMode,
    ExerciseSpec,
    PathShape,
    ReferenceLimits,
    VirtualPatientParams,
    WorkspaceCheck,
    check_limits,
)
from hardware.arm import forward_kinematics, inverse_kinematics_masked, singularity_margin_rad

if TYPE_CHECKING:
    from backend.control.messages import ExerciseStatus

__all__ = [
    "build_exercise",
    "endpoint_m",
    "spec_from_json",
    "spec_from_request",
    "spec_to_json",
    "status_json",
    "virtual_patient_from_request",
    "workspace_check",
]


def endpoint_m(settings: Settings, q_rad: tuple[float, float]) -> tuple[float, float]:
    """The endpoint (x, y) m of joint angles ``q_rad`` on this installation's arm."""
    p = forward_kinematics(settings.geometry(), np.asarray(q_rad, dtype=np.float64))
    return (float(p[0]), float(p[1]))


def workspace_check(
    settings: Settings, patient: Patient, q_near_rad: tuple[float, float]
) -> WorkspaceCheck:
    """The patient's workspace as a point check (module docstring)."""
    geometry = settings.geometry()
    lo = np.array(geometry.q_min_rad, dtype=np.float64)
    hi = np.array(geometry.q_max_rad, dtype=np.float64)
    if patient.q_min_rad is not None:
        lo = np.maximum(lo, np.asarray(patient.q_min_rad, dtype=np.float64))
    if patient.q_max_rad is not None:
        hi = np.minimum(hi, np.asarray(patient.q_max_rad, dtype=np.float64))
    near = np.asarray(q_near_rad, dtype=np.float64)
    branch = 1 if math.cos(near[0] - near[1]) >= 0.0 else -1
    margin_min_rad = settings.clinic_min_singularity_margin_rad

    def ok(x_m: float, y_m: float) -> bool:
        q, reachable = inverse_kinematics_masked(
            geometry, np.array([x_m, y_m]), branch=branch, q_near_rad=near
        )
        if not bool(reachable):
            return False
        return bool(
            np.all(q >= lo) and np.all(q <= hi) and singularity_margin_rad(q) >= margin_min_rad
        )

    return ok


def spec_from_request(body: ExerciseCreate, centre_m: tuple[float, float]) -> ExerciseSpec:
    """The exercise spec of a request (``ExerciseError`` naming what is wrong)."""
    a = body.assistance
    return ExerciseSpec(
        kind=ExerciseKind(body.kind),
        mode=ExerciseMode(body.mode),
        centre_m=centre_m,
        n_targets=body.n_targets,
        distance_m=body.distance_m,
        movement_time_s=body.movement_time_s,
        hold_s=body.hold_s,
        rest_s=body.rest_s,
        repetitions=body.repetitions,
        path=PathShape(body.path),
        size_m=body.size_m,
        speed_m_per_s=body.speed_m_per_s,
        laps=body.laps,
        duration_s=body.duration_s,
        lead_in_s=body.lead_in_s,
        k_scale_max=a.k_scale_max,
        k_scale_min=a.k_scale_min,
        k_scale_initial=a.k_scale_initial,
        k_step_down=a.k_step_down,
        k_step_up=a.k_step_up,
        lag_tolerance_m=a.lag_tolerance_m,
        success_assisted_share=a.success_assisted_share,
        reach_tolerance_m=a.reach_tolerance_m,
    )


def virtual_patient_from_request(vp: VirtualPatientIn | None) -> VirtualPatientParams | None:
    """The virtual patient's parameters (``ValueError`` when out of range)."""
    if vp is None:
        return None
    return VirtualPatientParams(
        weakness=vp.weakness,
        reaction_time_s=vp.reaction_time_s,
        mean_speed_m_per_s=vp.mean_speed_m_per_s,
        noise_force_n=vp.noise_force_n,
        seed=vp.seed,
    )


def build_exercise(spec: ExerciseSpec, workspace_ok: WorkspaceCheck) -> Exercise:
    """The exercise of ``spec`` in the workspace, within the reference's default speed and
    acceleration limits (``ExerciseError`` with the reason)."""
    exercise = spec.build(workspace_ok)
    check_limits(exercise, ReferenceLimits())
    return exercise


def _jsonable(value: Any) -> Any:
    if isinstance(value, StrEnum):
        return value.value
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def spec_to_json(spec: ExerciseSpec) -> dict[str, Any]:
    """The spec as stored and shown: every field, SI, enums as their values."""
    return {f.name: _jsonable(getattr(spec, f.name)) for f in dataclasses.fields(spec)}


def spec_from_json(data: Mapping[str, Any]) -> ExerciseSpec:
    """The spec stored by :func:`spec_to_json` (fields this build does not know are ignored)."""
    known = {f.name for f in dataclasses.fields(ExerciseSpec)}
    kw: dict[str, Any] = {k: v for k, v in data.items() if k in known}
    kw["kind"] = ExerciseKind(kw["kind"])
    kw["mode"] = ExerciseMode(kw["mode"])
    kw["centre_m"] = (float(kw["centre_m"][0]), float(kw["centre_m"][1]))
    if "path" in kw:
        kw["path"] = PathShape(kw["path"])
    return ExerciseSpec(**kw)


def virtual_patient_to_json(vp: VirtualPatientParams | None) -> dict[str, Any] | None:
    """The virtual patient's parameters as stored (every field), or None."""
    return None if vp is None else {f.name: getattr(vp, f.name) for f in dataclasses.fields(vp)}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _point(p: Any) -> list[float] | None:
    if p is None:
        return None
    x, y = float(p[0]), float(p[1])
    return [x, y] if math.isfinite(x) and math.isfinite(y) else None


def status_json(st: ExerciseStatus) -> dict[str, Any]:
    """The live status of the running exercise, JSON-ready (SI; non-finite numbers null)."""
    return {
        "kind": st.spec.kind.value,
        "mode": st.spec.mode.value,
        "elapsed_s": float(st.elapsed_s),
        "duration_s": float(st.duration_s),
        "p_ref_m": _point(st.p_ref_m),
        "p_cue_m": _point(st.p_cue_m),
        "k_scale": _finite(st.k_scale),
        "assistance_k_scale": _finite(st.assistance_k_scale),
        "mean_k_scale": _finite(st.mean_k_scale),
        "assisted": bool(st.assisted),
        "trial_index": None if st.trial_index is None else int(st.trial_index),
        "n_trials": int(st.n_trials),
        "trials_ended": int(st.trials_ended),
        "trials_succeeded": int(st.trials_succeeded),
        "finished": bool(st.finished),
        "virtual_patient": bool(st.virtual_patient),
    }


def describe(spec: ExerciseSpec) -> str:
    """A short human-readable name of the exercise (events, audit)."""
    if spec.kind is ExerciseKind.REACH:
        what = (
            f"reach, {spec.n_targets} targets at {spec.distance_m:.3f} m, "
            f"{spec.repetitions} repetition(s)"
        )
    elif spec.kind is ExerciseKind.TRACE:
        what = f"trace {spec.path.value}, size {spec.size_m:.3f} m, {spec.laps} lap(s)"
    else:
        what = f"free exploration, {spec.duration_s:g} s"
    return f"{what}, {spec.mode.value}"
