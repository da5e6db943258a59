"""Therapy exercises: paths, targets, modes and the per-cycle runner (layer: backend exercises).

Pure code for the control process to call each cycle; no I/O, no web, no control-loop code.

Public surface::

    from backend.exercises import (
        ExerciseMode, Prescription, ReferenceLimits, ExerciseRunner,
        centre_out, trace, free_exploration, line_path, circle_path, figure_eight_path,
    )

    exercise = centre_out(centre_m, workspace_ok=walls.contains, n_targets=8, distance_m=0.1)
    runner = ExerciseRunner(exercise, Prescription(mode=ExerciseMode.ASSIST_AS_NEEDED),
                            limits=ReferenceLimits(speed_m_per_s=clinic.endpoint_speed_limit))
    # every control cycle:
    cmd = runner.step(t_monotonic_s, p_endpoint_m)
    # K_cmd = cmd.k_scale * K_prescribed, spring toward cmd.p_ref_m, then the usual limits;
    # log cmd.events, record cmd.assisted in the black box.
"""

from backend.exercises.limiter import RampLimiter, ReferenceLimiter, ReferenceLimits
from backend.exercises.minimum_jerk import minimum_jerk_fraction, minimum_jerk_trajectory_m
from backend.exercises.paths import (
    Path,
    circle_path,
    figure_eight_path,
    line_path,
    polyline_path,
)
from backend.exercises.plan import (
    Exercise,
    ExerciseError,
    ExerciseKind,
    Leg,
    Timing,
    WorkspaceCheck,
    centre_out,
    centre_out_targets_m,
    free_exploration,
    trace,
)
from backend.exercises.runner import (
    EventKind,
    ExerciseEvent,
    ExerciseMode,
    ExerciseRunner,
    Prescription,
    ReferenceCommand,
    check_limits,
)
from backend.exercises.spec import ExerciseSpec, PathShape, exercise_geometry
from backend.exercises.virtual_patient import PatientOutput, VirtualPatient, VirtualPatientParams

__all__ = [
    "EventKind",
    "Exercise",
    "ExerciseError",
    "ExerciseEvent",
    "ExerciseKind",
    "ExerciseMode",
    "ExerciseRunner",
    "ExerciseSpec",
    "Leg",
    "Path",
    "PathShape",
    "PatientOutput",
    "Prescription",
    "RampLimiter",
    "ReferenceCommand",
    "ReferenceLimiter",
    "ReferenceLimits",
    "Timing",
    "VirtualPatient",
    "VirtualPatientParams",
    "WorkspaceCheck",
    "centre_out",
    "centre_out_targets_m",
    "check_limits",
    "circle_path",
    "exercise_geometry",
    "figure_eight_path",
    "free_exploration",
    "line_path",
    "minimum_jerk_fraction",
    "minimum_jerk_trajectory_m",
    "polyline_path",
    "trace",
]
