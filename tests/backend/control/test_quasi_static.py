"""Quasi-static stiffness in simulation: the controllers as the loop runs them (500 Hz, command
quantised through the codec, MIT law rendered by the 'firmware' every plant sub-step) on the
arm plant, stepped deterministically in-process."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from backend.control import ArmReading, ControllerConfig, ModeManager, Prescription, estimate_state
from backend.stiffness import Method, map_stiffness, stiffness_matrix, torque_law
from hardware.ak70_10 import CommandValues, decode_command, encode_command, motor_model
from hardware.arm import DEFAULT_GEOMETRY, forward_kinematics, jacobian
from hardware.sim import ArmPlant, PlantParams

GEOM = DEFAULT_GEOMETRY
MODEL = motor_model("AK70-10")
Q0 = np.radians([30.0, 30.0])
K = stiffness_matrix(1500.0, 1500.0)
PERIOD_S = 0.002


def prescription(method: Method) -> Prescription:
    r = map_stiffness(GEOM, Q0, K, (0.03, 0.0), method)
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    return Prescription(
        q0_rad=(float(Q0[0]), float(Q0[1])),
        k_n_per_m=((1500.0, 0.0), (0.0, 1500.0)),
        method=method,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.03, 0.0),
    )


def simulate(
    p: Prescription, f_on_arm_n: NDArray[np.float64], t_end_s: float = 2.5
) -> NDArray[np.float64]:
    """Endpoint displacement at rest under a constant push, m."""
    plant = ArmPlant(PlantParams(substep_s=5e-4, link_viscous_nm_s_per_rad=(0.5, 0.5)), q_rad=Q0)
    plant.set_external_force(f_on_arm_n)
    modes = ModeManager(GEOM, ControllerConfig(ramp_s=0.05))
    modes.set_prescription(p, 0.0)
    tau = (0.0, 0.0)
    t = 0.0
    for _ in range(round(t_end_s / PERIOD_S)):
        q, qd = plant.motor_state()
        reading = ArmReading(
            t, (q[0], q[1]), (qd[0], qd[1]), tau, (True, True), (True, True), (None, None), None, ()
        )
        cmd = modes.command(estimate_state(GEOM, reading), t)
        wire = [
            decode_command(
                MODEL,
                encode_command(
                    MODEL,
                    p_des_rad=cmd.q_des_rad[i],
                    v_des_rad_per_s=cmd.qd_des_rad_per_s[i],
                    kp_nm_per_rad=cmd.kp_nm_per_rad[i],
                    kd_nms_per_rad=cmd.kd_nms_per_rad[i],
                    t_ff_nm=cmd.tau_ff_nm[i],
                ).data,
            )
            for i in (0, 1)
        ]

        def firmware(
            _t: float,
            qm: NDArray[np.float64],
            qdm: NDArray[np.float64],
            wire: list[CommandValues] = wire,
        ) -> NDArray[np.float64]:
            out = [
                c.kp_nm_per_rad * (c.p_des_rad - qm[i])
                + c.kd_nms_per_rad * (c.v_des_rad_per_s - qdm[i])
                + c.t_ff_nm
                for i, c in enumerate(wire)
            ]
            return np.clip(out, -25.0, 25.0)

        plant.step(firmware, PERIOD_S)  # tau stays 0: these controllers do not use it
        t += PERIOD_S
    assert float(np.max(np.abs(plant.state.qd_rad_per_s))) < 1e-4, "not at rest"
    return plant.state.p_m - forward_kinematics(GEOM, Q0)


def predicted_displacement(method: Method, f_on_arm_n: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rest point of the mapper's torque law under the push: tau(q) + J(q)^T f = 0 (Newton)."""
    p = prescription(method)
    law = torque_law(GEOM, method, K, Q0, np.asarray(p.kp_nm_per_rad))
    q = Q0.copy()
    for _ in range(50):
        g = law(q) + jacobian(GEOM, q).T @ f_on_arm_n
        h = 1e-7
        jac = np.column_stack(
            [(law(q + h * e) + jacobian(GEOM, q + h * e).T @ f_on_arm_n - g) / h for e in np.eye(2)]
        )
        step = np.linalg.solve(jac, -g)
        q = q + step
        if np.linalg.norm(step) < 1e-12:
            break
    return forward_kinematics(GEOM, q) - forward_kinematics(GEOM, Q0)


def test_paper_gains_give_the_mapper_predicted_displacement() -> None:
    f = K @ np.array([0.03, 0.0])  # the push that the paper's 30 mm design point answers
    predicted = predicted_displacement(Method.PAPER, f)
    assert np.linalg.norm(predicted - [0.03, 0.0]) < 0.1 * 0.03  # the design point, roughly
    got = simulate(prescription(Method.PAPER), f)
    assert np.linalg.norm(got - predicted) <= 0.02 * np.linalg.norm(predicted)


@pytest.mark.parametrize("angle_deg", [0, 45, 90, 135, 180, 225, 270, 315])
def test_hybrid_renders_k_in_every_direction(angle_deg: float) -> None:
    a = math.radians(angle_deg)
    f = 30.0 * np.array([math.cos(a), math.sin(a)])
    expected = np.linalg.solve(K, f)  # K d = f at rest: 20 mm
    got = simulate(prescription(Method.HYBRID), f)
    assert np.linalg.norm(got - expected) <= 0.02 * np.linalg.norm(expected)
