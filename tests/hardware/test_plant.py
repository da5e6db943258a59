"""Tests of the simulated arm plant (hardware.sim.plant)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.arm import forward_kinematics, jacobian
from hardware.sim.plant import (
    ArmPlant,
    PlantParams,
    SettleTimeoutError,
    coriolis_nm,
    mass_matrix,
    settle,
    static_equilibrium,
)

FRICTIONLESS = PlantParams(substep_s=5e-4)
angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
rates = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
scales = st.floats(min_value=0.1, max_value=10.0, allow_nan=False)


def _e(alpha: float) -> np.ndarray:
    return np.array([math.cos(alpha), math.sin(alpha)])


def _kinetic_energy_from_bodies(p: PlantParams, q: np.ndarray, qd: np.ndarray) -> float:
    """Independent KE: centre-of-mass velocities by central differences of body positions."""
    g = p.geometry
    l1, a, th0 = g.l1_m, g.input_link_m, g.fourbar_offset_rad

    def centres(qq: np.ndarray) -> list[np.ndarray]:
        t1, t2 = float(qq[0]), float(qq[1])
        psi = t2 - math.pi / 2 + th0  # crank, parallel to link 2's rear extension
        return [
            p.link1_com_m * _e(t1),
            l1 * _e(t1) + p.link2_com_m * _e(t2 + math.pi / 2),
            forward_kinematics(g, qq),
            a * _e(psi) + 0.5 * l1 * _e(t1),  # coupler: parallel to link 1
        ]

    eps = 1e-6
    plus, minus = centres(q + eps * qd), centres(q - eps * qd)
    masses = [p.link1_mass_kg, p.link2_mass_kg, p.endpoint_mass_kg, p.coupler_mass_kg]
    ke = sum(
        0.5 * m * float(np.sum(((rp - rm) / (2 * eps)) ** 2))
        for m, rp, rm in zip(masses, plus, minus, strict=True)
    )
    # rotations: link 1 and coupler turn with theta1; link 2 and crank with theta2
    ke += 0.5 * (p.link1_inertia_kg_m2 + p.coupler_inertia_kg_m2) * qd[0] ** 2
    ke += 0.5 * (p.link2_inertia_kg_m2 + p.crank_inertia_kg_m2) * qd[1] ** 2
    jr = p.reflected_rotor_inertia_kg_m2
    ke += 0.5 * (jr[0] * qd[0] ** 2 + jr[1] * qd[1] ** 2)
    return float(ke)


@settings(max_examples=200, deadline=None)
@given(t1=angles, t2=angles, s1=scales, s2=scales, s3=scales)
def test_mass_matrix_is_symmetric_positive_definite(
    t1: float, t2: float, s1: float, s2: float, s3: float
) -> None:
    p = dataclasses.replace(
        PlantParams(),
        link1_mass_kg=0.45 * s1,
        link2_mass_kg=0.30 * s2,
        coupler_mass_kg=0.06 * s3,
        endpoint_mass_kg=0.1 * s1 * s3,
    )
    for include_rotors in (True, False):
        m = mass_matrix(p, np.array([t1, t2]), include_rotors=include_rotors)
        assert np.array_equal(m, m.T)
        assert np.all(np.linalg.eigvalsh(m) > 0.0)


@settings(max_examples=100, deadline=None)
@given(t1=angles, t2=angles, v1=rates, v2=rates)
def test_mass_matrix_matches_kinetic_energy_of_the_bodies(
    t1: float, t2: float, v1: float, v2: float
) -> None:
    p = PlantParams()
    q, qd = np.array([t1, t2]), np.array([v1, v2])
    expected = _kinetic_energy_from_bodies(p, q, qd)
    got = 0.5 * qd @ mass_matrix(p, q) @ qd
    assert got == pytest.approx(expected, rel=1e-7, abs=1e-10)


def test_mass_matrix_is_vectorised_and_decoupled_at_the_zero_pose() -> None:
    p = PlantParams()
    grid = np.random.default_rng(3).uniform(-2, 2, size=(4, 5, 2))
    m = mass_matrix(p, grid)
    assert m.shape == (4, 5, 2, 2)
    assert np.allclose(m[1, 2], mass_matrix(p, grid[1, 2]))
    m0 = mass_matrix(p, np.zeros(2))
    assert abs(m0[0, 1]) < 0.02 * math.sqrt(m0[0, 0] * m0[1, 1])


@settings(max_examples=50, deadline=None)
@given(t1=angles, t2=angles, v1=rates, v2=rates)
def test_coriolis_matches_christoffel_symbols_of_the_mass_matrix(
    t1: float, t2: float, v1: float, v2: float
) -> None:
    p = PlantParams()
    q, qd = np.array([t1, t2]), np.array([v1, v2])
    eps = 1e-6
    dm = np.stack(
        [
            (mass_matrix(p, q + eps * e) - mass_matrix(p, q - eps * e)) / (2 * eps)
            for e in np.eye(2)
        ],
        axis=-1,
    )  # dm[i, j, k] = dM_ij / dq_k
    c = np.einsum("ijk,j,k->i", dm, qd, qd) - 0.5 * np.einsum("jki,j,k->i", dm, qd, qd)
    assert np.allclose(coriolis_nm(p, q, qd), c, atol=1e-7)


def test_kinetic_energy_is_conserved_without_torque_or_friction() -> None:
    plant = ArmPlant(FRICTIONLESS, q_rad=(0.3, 0.2), qd_rad_per_s=(2.0, -3.0))
    e0 = plant.kinetic_energy_j()
    worst = 0.0
    for _ in range(100):
        plant.step((0.0, 0.0), 0.1)
        worst = max(worst, abs(plant.kinetic_energy_j() - e0) / e0)
    assert plant.time_s == pytest.approx(10.0)
    assert worst < 1e-4
    # the arm really moved through many configurations
    assert abs(plant.state.q_rad[0] - 0.3) > 1.0


def test_energy_is_conserved_through_an_undamped_backlashed_transmission() -> None:
    params = dataclasses.replace(
        PlantParams(),
        backlash_rad=(0.01, 0.02),
        link_stiffness_nm_per_rad=(800.0, 600.0),
        transmission_damping_nm_s_per_rad=(0.0, 0.0),
    )
    plant = ArmPlant(params, q_rad=(0.1, -0.2), qd_rad_per_s=(1.0, -2.0))
    plant.reset((0.1, -0.2), (1.0, -2.0), qd_motor_rad_per_s=(3.0, 1.0))
    e0 = plant.kinetic_energy_j()
    plant.step((0.0, 0.0), 1.0)
    e1 = plant.kinetic_energy_j() + plant.elastic_energy_j()
    assert abs(e1 - e0) / e0 < 1e-4
    assert not np.allclose(plant.state.q_motor_rad, plant.state.q_rad)


def test_joint_spring_settles_where_torque_balances_the_endpoint_force() -> None:
    q0 = np.array([math.radians(30.0), math.radians(30.0)])
    k = np.array([40.0, 25.0])
    f_ext = np.array([3.0, -2.0])

    def spring(_t: float, q: np.ndarray, _qd: np.ndarray) -> np.ndarray:
        return -k * (q - q0)

    q = static_equilibrium(PlantParams(), spring, f_ext, q0)
    residual = -k * (q - q0) + jacobian(PlantParams().geometry, q).T @ f_ext
    assert np.max(np.abs(residual)) < 1e-5
    assert np.max(np.abs(q - q0)) > 0.01  # it did move
    from_plant = static_equilibrium(ArmPlant(q_rad=(1.0, 1.0)), spring, f_ext, q0)
    assert np.allclose(from_plant, q, atol=1e-9)  # only the plant's parameters are used

    # The same rest point by stepping the plant with a damped spring law each sub-step.
    plant = ArmPlant(q_rad=q0)
    plant.set_external_force(f_ext)
    for _ in range(300):
        plant.step(lambda t, qm, qdm: spring(t, qm, qdm) - 0.8 * qdm, 0.01)
    assert np.allclose(plant.state.q_rad, q, atol=1e-6)
    assert np.allclose(plant.state.f_endpoint_n, f_ext)


def test_static_equilibrium_without_a_restoring_torque_times_out() -> None:
    with pytest.raises(SettleTimeoutError):
        static_equilibrium(
            PlantParams(), lambda t, q, qd: np.zeros(2), (1.0, 0.0), (0.0, 0.0), max_time_s=0.2
        )


@pytest.mark.parametrize(
    "params",
    [
        dataclasses.replace(FRICTIONLESS, viscous_nm_s_per_rad=(0.05, 0.05)),
        dataclasses.replace(FRICTIONLESS, coulomb_nm=(0.2, 0.2)),
        dataclasses.replace(FRICTIONLESS, link_viscous_nm_s_per_rad=(0.05, 0.0)),
    ],
    ids=["viscous", "coulomb", "link_viscous"],
)
def test_friction_dissipates_energy(params: PlantParams) -> None:
    plant = ArmPlant(params, q_rad=(0.3, 0.2), qd_rad_per_s=(2.0, -3.0))
    energies = [plant.kinetic_energy_j()]
    for _ in range(50):
        plant.step((0.0, 0.0), 0.02)
        energies.append(plant.kinetic_energy_j())
    assert np.all(np.diff(energies) <= 1e-12)
    assert energies[-1] < 0.5 * energies[0]


BACKLASH_RAD = math.radians(1.0)
BACKLASHED = dataclasses.replace(
    PlantParams(), backlash_rad=(BACKLASH_RAD, BACKLASH_RAD), viscous_nm_s_per_rad=(0.05, 0.05)
)


def test_backlash_moves_the_motor_inside_the_dead_band_without_moving_the_link() -> None:
    plant = ArmPlant(BACKLASHED, q_rad=(0.2, 0.1))
    target = np.array([0.2, 0.1]) + np.array([0.4, -0.4]) * BACKLASH_RAD

    def pd(_t: float, qm: np.ndarray, qdm: np.ndarray) -> np.ndarray:
        return -5.0 * (qm - target) - 0.3 * qdm

    for _ in range(50):
        state = plant.step(pd, 0.01)
    assert np.allclose(state.q_motor_rad, target, atol=1e-4)
    assert np.array_equal(state.q_rad, [0.2, 0.1])  # not a single bit moved
    assert np.array_equal(state.qd_rad_per_s, [0.0, 0.0])

    # Outside the dead-band the link follows.
    target = target + np.array([2.0, 0.0]) * BACKLASH_RAD
    for _ in range(100):
        state = plant.step(pd, 0.01)
    assert state.q_rad[0] > 0.2 + BACKLASH_RAD


def test_backlash_torque_reversal_on_the_pinned_rig_is_a_dead_band() -> None:
    q0 = np.array([0.0, 0.0])
    plant = ArmPlant(BACKLASHED, q_rad=q0)
    plant.pin_endpoint(forward_kinematics(BACKLASHED.geometry, q0))
    tau_nm = 0.5

    def push(sign: float) -> tuple[np.ndarray, np.ndarray]:
        state = settle(plant, lambda t, q, qd: np.full(2, sign * tau_nm), v_tol_rad_per_s=1e-6)
        return np.array(state.q_motor_rad), np.array(state.q_rad)

    qm_plus, q_plus = push(+1.0)
    qm_minus, q_minus = push(-1.0)
    k_t = BACKLASHED.transmission_stiffness_nm_per_rad[0]
    motor_travel = qm_plus - qm_minus
    assert np.allclose(motor_travel, BACKLASH_RAD + 2 * tau_nm / k_t, rtol=0.02)
    assert np.max(np.abs(q_plus - q_minus)) < 0.02 * BACKLASH_RAD

    # Without backlash the motor side is the link side.
    rigid = ArmPlant(q_rad=q0)
    rigid.pin_endpoint(forward_kinematics(BACKLASHED.geometry, q0))
    qm, _ = rigid.motor_state()
    assert np.array_equal(qm, rigid.state.q_rad)


def _apparent_stiffness_x_n_per_m(params: PlantParams, kp_nm_per_rad: float) -> float:
    q0 = np.zeros(2)
    f = np.array([2.0, 0.0])
    q = static_equilibrium(params, lambda t, qm, qd: -kp_nm_per_rad * (qm - q0), f, q0)
    dx = forward_kinematics(params.geometry, q)[0] - forward_kinematics(params.geometry, q0)[0]
    return float(f[0] / dx)


def test_link_compliance_lowers_the_apparent_stiffness() -> None:
    kp = 60.0
    l2 = PlantParams().geometry.l2_m
    rigid = _apparent_stiffness_x_n_per_m(PlantParams(), kp)
    assert rigid == pytest.approx(kp / l2**2, rel=0.02)  # at (0, 0), x moves only joint 2
    compliant_params = dataclasses.replace(PlantParams(), link_stiffness_nm_per_rad=(200.0, 200.0))
    compliant = _apparent_stiffness_x_n_per_m(compliant_params, kp)
    k_t = compliant_params.transmission_stiffness_nm_per_rad[1]
    series = 1.0 / (1.0 / kp + 1.0 / k_t)
    assert compliant < 0.8 * rigid
    assert compliant == pytest.approx(series / l2**2, rel=0.02)


def test_pinned_endpoint_reaction_balances_the_motor_torque() -> None:
    q0 = np.array([math.radians(30.0), math.radians(30.0)])
    params = dataclasses.replace(PlantParams(), viscous_nm_s_per_rad=(0.1, 0.1))
    plant = ArmPlant(params, q_rad=q0)
    p0 = forward_kinematics(params.geometry, q0)
    plant.pin_endpoint(p0)
    tau = np.array([1.5, -0.8])
    state = settle(plant, lambda t, q, qd: tau)
    assert plant.pinned
    j = jacobian(params.geometry, state.q_rad)
    assert np.allclose(j.T @ state.f_constraint_n, -tau, atol=1e-6)
    assert np.allclose(state.f_endpoint_n, state.f_constraint_n)
    assert np.linalg.norm(state.p_m - p0) < 1e-3  # a stiff pin: sub-millimetre deflection
    plant.release_pin()
    assert not plant.pinned
    assert np.array_equal(plant.state.f_constraint_n, [0.0, 0.0])


def test_moving_pin_drags_the_endpoint() -> None:
    q0 = np.array([0.0, 0.0])
    plant = ArmPlant(q_rad=q0)
    p0 = forward_kinematics(plant.params.geometry, q0)
    plant.pin_endpoint(p0, v_m_per_s=(0.01, 0.0))
    state = plant.step((0.0, 0.0), 1.0)
    assert state.p_m == pytest.approx(p0 + np.array([0.01, 0.0]), abs=2e-4)


def test_plant_is_deterministic_and_sub_steps_are_exact() -> None:
    def run(chunks: int) -> np.ndarray:
        plant = ArmPlant(BACKLASHED, q_rad=(0.1, 0.2), qd_rad_per_s=(1.0, 0.5))
        plant.set_external_force((0.5, -0.3))
        for _ in range(chunks):
            plant.step((0.3, -0.2), 0.05 / chunks)
        return np.concatenate([plant.state.q_rad, plant.state.q_motor_rad])

    assert np.array_equal(run(1), run(1))
    assert np.allclose(run(1), run(50), atol=1e-12)


def test_state_snapshot_is_read_only_and_consistent() -> None:
    plant = ArmPlant(q_rad=(0.3, 0.1), qd_rad_per_s=(0.2, -0.1))
    state = plant.state
    with pytest.raises(ValueError, match="read-only"):
        state.q_rad[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.time_s = 3.0  # type: ignore[misc]
    g = plant.params.geometry
    assert np.allclose(state.p_m, forward_kinematics(g, state.q_rad))
    assert np.allclose(state.v_m_per_s, jacobian(g, state.q_rad) @ state.qd_rad_per_s)
    qm, qdm = plant.motor_state()
    assert np.array_equal(qm, state.q_rad)
    assert np.array_equal(qdm, state.qd_rad_per_s)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"link1_mass_kg": -0.1}, "link1_mass_kg must be non-negative"),
        ({"link2_com_m": math.nan}, "link2_com_m must be non-negative and not NaN"),
        ({"viscous_nm_s_per_rad": (0.1, -0.1)}, "viscous_nm_s_per_rad must be non-negative"),
        ({"rotor_inertia_kg_m2": (0.0, 5e-5)}, "rotor_inertia_kg_m2 must be positive"),
        ({"substep_s": 0.0}, "substep_s must be positive"),
        ({"backlash_rad": (0.01,)}, "backlash_rad must be a pair"),
        ({"pin_stiffness_n_per_m": math.inf}, "pin_stiffness_n_per_m must be finite"),
        (
            {"backlash_rad": (0.01, 0.0), "gear_stiffness_nm_per_rad": (math.inf, math.inf)},
            "needs a finite gear or link stiffness",
        ),
        ({"integrator": "euler"}, "integrator must be 'rk4' or 'semi_implicit_euler'"),
    ],
)
def test_params_reject_bad_values(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PlantParams(), **changes)  # type: ignore[arg-type]


def test_step_rejects_bad_arguments() -> None:
    plant = ArmPlant()
    with pytest.raises(ValueError, match="dt_s must be positive and finite"):
        plant.step((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="tau_nm must be finite"):
        plant.step((0.0, math.nan), 0.01)
    with pytest.raises(ValueError, match="tau_nm must have shape"):
        plant.step((0.0, 0.0, 0.0), 0.01)
    with pytest.raises(ValueError, match="rigid transmission has no separate motor state"):
        plant.reset((0.0, 0.0), q_motor_rad=(0.1, 0.0))  # rigid: no motor state
