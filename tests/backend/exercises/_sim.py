"""A point mass on the endpoint spring, driven by the runner and a virtual patient (tests)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.exercises import ExerciseEvent, ExerciseRunner, VirtualPatient

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SimResult:
    t_s: FloatArray
    p_m: FloatArray
    p_ref_m: FloatArray
    k_scale: FloatArray
    assisted: NDArray[np.bool_]
    force_n: FloatArray
    events: list[ExerciseEvent]


def simulate(
    runner: ExerciseRunner,
    patient: VirtualPatient | None,
    *,
    p0_m: tuple[float, float],
    k_n_per_m: float = 300.0,
    mass_kg: float = 2.0,
    friction_n_s_per_m: float = 2.0,
    dt_s: float = 0.002,
    t_extra_s: float = 0.0,
) -> SimResult:
    """Semi-implicit Euler: m a = k_scale (K (p_ref - p) - D v) + F_patient - b v.

    D = 2 * 0.7 * sqrt(K m): the robot's spring is damped like the control process's.
    force_n records the robot's spring force on the hand (what the F/T sensor would see).
    """
    n = math.ceil((runner.exercise.t_total_s + t_extra_s) / dt_s) + 1
    d_n_s_per_m = 1.4 * math.sqrt(k_n_per_m * mass_kg)
    x, y = p0_m
    vx = vy = 0.0
    out_t = np.empty(n)
    out_p = np.empty((n, 2))
    out_ref = np.empty((n, 2))
    out_k = np.empty(n)
    out_a = np.empty(n, dtype=np.bool_)
    out_f = np.empty((n, 2))
    events: list[ExerciseEvent] = []
    for i in range(n):
        t = i * dt_s
        cmd = runner.step(t, (x, y))
        events.extend(cmd.events)
        fx = cmd.k_scale * (k_n_per_m * (cmd.p_ref_m[0] - x) - d_n_s_per_m * vx)
        fy = cmd.k_scale * (k_n_per_m * (cmd.p_ref_m[1] - y) - d_n_s_per_m * vy)
        px = py = 0.0
        if patient is not None:
            action = patient.step(t, (x, y), (vx, vy), cmd.p_cue_m)
            px, py = action.force_n
        out_t[i], out_p[i], out_ref[i] = t, (x, y), cmd.p_ref_m
        out_k[i], out_a[i], out_f[i] = cmd.k_scale, cmd.assisted, (fx, fy)
        vx += dt_s * (fx + px - friction_n_s_per_m * vx) / mass_kg
        vy += dt_s * (fy + py - friction_n_s_per_m * vy) / mass_kg
        x += dt_s * vx
        y += dt_s * vy
    return SimResult(out_t, out_p, out_ref, out_k, out_a, out_f, events)
