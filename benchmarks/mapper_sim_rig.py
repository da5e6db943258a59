"""Measure a prescription's directional stiffness on the simulated rig (benchmarks' helper).

The real chain: :class:`backend.control.controllers.ModeManager` (the control process's
controllers) -> :class:`backend.control.arm.CanArm` -> the driver and the AK70-10 codec ->
python-can's virtual bus -> the firmware twins -> the arm plant pinned to the carriage
(:class:`backend.validation.rig.SimRig`), in simulated time. The force is the pin's constraint
force on the arm (what holds the endpoint), the displacement the endpoint's own.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from backend.control.arm import JointCommand
from backend.control.config import ControllerConfig
from backend.control.controllers import ModeManager, Prescription
from backend.control.estimator import estimate_state
from backend.stiffness import Method
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.rig import SimRig

FloatArray = NDArray[np.float64]
PERIOD_S = 0.002


def prescription_of(
    q0: FloatArray, k: FloatArray, kp: FloatArray, kd: FloatArray, method: Method
) -> Prescription:
    """The control process's prescription value."""
    return Prescription(
        q0_rad=(float(q0[0]), float(q0[1])),
        k_n_per_m=((float(k[0, 0]), float(k[0, 1])), (float(k[1, 0]), float(k[1, 1]))),
        method=method,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.0, 0.03),
    )


class RigSession:
    """One mount of the simulated rig at a pose, along a direction, under a prescription."""

    def __init__(self, rig: SimRig, p: Prescription, u: FloatArray, *, legacy_hybrid: bool) -> None:
        self.rig = rig
        rig.prepare(p.q0_rad, (float(u[0]), float(u[1])))
        rig.actuator.set_speed(0.02)
        self.reading = rig.arm.enable()
        self.modes = ModeManager(rig.geometry, ControllerConfig(ramp_s=0.05))
        self.p = p
        self.legacy = legacy_hybrid and p.method is Method.HYBRID
        self.modes.set_prescription(p, rig.now_s())

    def _command(self) -> JointCommand:
        state = estimate_state(self.rig.geometry, self.reading)
        cmd = self.modes.command(state, self.rig.now_s())
        if self.legacy and self.modes.ramp_progress >= 1.0:
            from backend.stiffness import hybrid_feedforward_nm

            p = self.p
            ff = hybrid_feedforward_nm(
                self.rig.geometry, p.k_n_per_m, p.q0_rad, p.kp_nm_per_rad, state.q_rad
            )
            cmd = JointCommand(
                q_des_rad=p.q0_rad,
                kp_nm_per_rad=p.kp_nm_per_rad,
                kd_nms_per_rad=p.kd_nms_per_rad,
                tau_ff_nm=(float(ff[0]), float(ff[1])),
            )
        return cmd

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s / PERIOD_S)):
            self.reading = self.rig.arm.cycle(self._command())
            if self.reading.faults:
                raise RuntimeError("; ".join(f.message for f in self.reading.faults))
            self.rig.wait_next_cycle(PERIOD_S)

    def hold_force(
        self, settle_s: float = 0.3, sample_s: float = 0.1
    ) -> tuple[FloatArray, FloatArray]:
        """Settle, then the mean (force on the arm from the pin, endpoint position)."""
        self.run(settle_s)
        f, p = [], []
        for _ in range(round(sample_s / PERIOD_S)):
            self.run(PERIOD_S)
            st = self.rig.hw.plant.state
            f.append(np.array(st.f_constraint_n))
            p.append(np.array(st.p_m))
        return np.mean(f, axis=0), np.mean(p, axis=0)

    def move_to(self, s_m: float) -> None:
        self.rig.actuator.move_to(s_m)
        while self.rig.actuator.moving:
            self.run(0.02)

    def close(self) -> None:
        self.rig.arm.safe_state()


def measure_directional_k(
    p: Prescription, u: FloatArray, amplitudes_m: tuple[float, ...], *, legacy_hybrid: bool = False
) -> list[float]:
    """u . (F(p0 + A u) - F(p0)) / (u . (p(A) - p0)) on the simulated rig, per amplitude."""
    rig = SimRig(sim_rig_config(SimPreset.IDEAL))
    try:
        s = RigSession(rig, p, u, legacy_hybrid=legacy_hybrid)
        s.run(0.06)
        f0, x0 = s.hold_force()
        out = []
        for a in amplitudes_m:
            s.move_to(a)
            f1, x1 = s.hold_force()
            out.append(float(u @ (f1 - f0) / (u @ (x1 - x0))))
        s.close()
        return out
    finally:
        rig.close()
