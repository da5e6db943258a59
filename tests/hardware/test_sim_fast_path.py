"""The simulator's hot path gives the reference path's trajectories (hardware.sim).

``ArmPlant.advance`` against ``ArmPlant.step`` per sub-step, and ``FirmwareTwinGroup`` with and
without ``hot_path``, over 1 s of simulated time with torques that vary every sub-step: rigid
(with and without endpoint force, pin, Coulomb friction) and elastic/backlashed transmissions.
The hot path repeats the reference arithmetic operation by operation, so the states agree to
1e-12 (in practice bit for bit).
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from typing import Literal

import numpy as np
import pytest

from hardware.ak70_10 import MOTOR_MODELS, SpecialFrame, encode_command
from hardware.can_driver import RawFrame
from hardware.sim.firmware_twin import (
    FirmwareTwin,
    FirmwareTwinGroup,
    MotorStatePlantAdapter,
    PairLawPlant,
    PairTorqueLaw,
    TwinConfig,
)
from hardware.sim.plant import ArmPlant, MotorPair, PlantError, PlantParams

AK70 = MOTOR_MODELS["AK70-10"]
TOL = 1e-12
RIGID = PlantParams(viscous_nm_s_per_rad=(0.05, 0.05))
PARAMS = {
    "rigid": RIGID,
    "rigid_friction": dataclasses.replace(
        RIGID, coulomb_nm=(0.08, 0.05), link_viscous_nm_s_per_rad=(0.01, 0.02)
    ),
    "rigid_euler": dataclasses.replace(RIGID, integrator="semi_implicit_euler"),
    "rigid_fine": dataclasses.replace(RIGID, substep_s=5e-5),  # two plant sub-steps per step
    "backlash": dataclasses.replace(RIGID, backlash_rad=(0.01, 0.004)),
    "elastic_backlash": dataclasses.replace(
        RIGID, backlash_rad=(0.006, 0.0), link_stiffness_nm_per_rad=(2.0e3, 3.0e3)
    ),
}
Load = Literal["free", "force", "pin"]
SATURATING = encode_command(
    AK70, p_des_rad=12.0, v_des_rad_per_s=0.0, kp_nm_per_rad=500.0, kd_nms_per_rad=0.0, t_ff_nm=0.0
).data


def _law(q1: float, q2: float, qd1: float, qd2: float) -> tuple[float, float]:
    """A state-dependent torque with a fast ripple: different at every sub-step."""
    return (
        25.0 * (0.55 - q1) - 0.6 * qd1 + 0.4 * math.sin(300.0 * q1),
        18.0 * (0.35 - q2) - 0.4 * qd2 + 0.2 * math.cos(200.0 * q2),
    )


def _plant(params: PlantParams, load: Load) -> ArmPlant:
    plant = ArmPlant(params, q_rad=(0.2, 0.6), qd_rad_per_s=(0.8, -0.5))
    if load == "force":
        plant.set_external_force((3.0, -2.0))
    elif load == "pin":
        p = plant.state.p_m
        plant.pin_endpoint((p[0] + 1e-3, p[1] - 5e-4), v_m_per_s=(0.01, -0.02))
    return plant


def _full_state(plant: ArmPlant) -> np.ndarray:
    s = plant.state
    return np.concatenate(
        [s.q_rad, s.qd_rad_per_s, s.q_motor_rad, s.qd_motor_rad_per_s, s.f_endpoint_n]
    )


@pytest.mark.parametrize("load", ["free", "force", "pin"])
@pytest.mark.parametrize("name", list(PARAMS))
def test_advance_matches_step_over_one_second(name: str, load: Load) -> None:
    params = PARAMS[name]
    ref, hot = _plant(params, load), _plant(params, load)
    dt, steps = 1e-4, 10_000
    for _ in range(steps):
        q, qd = ref.motor_state()
        ref.step(_law(float(q[0]), float(q[1]), float(qd[0]), float(qd[1])), dt)
    out = (0.0, 0.0, 0.0, 0.0)
    for _ in range(steps // 20):  # 2 ms per call, as the control loop's simulated arm
        out = hot.advance(_law, steps=20, dt_s=dt)
    assert np.allclose(_full_state(hot), _full_state(ref), rtol=0.0, atol=TOL)
    assert hot.time_s == pytest.approx(ref.time_s, abs=TOL)
    q, qd = hot.motor_state()
    assert out == (q[0], q[1], qd[0], qd[1])
    assert float(np.max(np.abs(_full_state(ref)))) > 0.1  # it moved: not a trivial match


def test_advance_zero_steps_and_bad_arguments() -> None:
    plant = ArmPlant(q_rad=(0.1, 0.2))
    assert plant.advance(_law, steps=0, dt_s=1e-4) == (0.1, 0.2, 0.0, 0.0)
    assert plant.time_s == 0.0
    with pytest.raises(ValueError, match="dt_s must be positive and finite"):
        plant.advance(_law, steps=1, dt_s=0.0)
    with pytest.raises(ValueError, match="steps must be non-negative"):
        plant.advance(_law, steps=-1, dt_s=1e-4)


@pytest.mark.parametrize("name", ["rigid", "elastic_backlash"])
def test_advance_reports_divergence(name: str) -> None:
    plant = ArmPlant(PARAMS[name])
    with pytest.raises(PlantError):
        plant.advance(lambda *_: (math.inf, 0.0), steps=3, dt_s=1e-4)


def test_state_snapshot_matches_its_parts() -> None:
    plant = _plant(RIGID, "pin")
    s = plant.state
    assert s.f_endpoint_n.tolist() == list(plant.endpoint_force_n())
    for arr in (s.q_rad, s.p_m, s.f_constraint_n):
        assert arr.shape == (2,)
        assert not arr.flags.writeable


class _ReferenceOnly:
    """The same plant behind the plain :class:`Plant` protocol (no hot path)."""

    def __init__(self, plant: ArmPlant) -> None:
        self._adapter = MotorStatePlantAdapter(plant)

    def step(self, tau_nm: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        return self._adapter.step(tau_nm, dt_s)

    def motor_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._adapter.motor_state()


def _group(params: PlantParams, *, hot: bool) -> tuple[FirmwareTwinGroup, ArmPlant]:
    plant = ArmPlant(params, q_rad=(0.3, 0.4))
    twins = [FirmwareTwin(TwinConfig(motor_id=i)) for i in (1, 2)]
    adapter = MotorStatePlantAdapter(plant) if hot else _ReferenceOnly(plant)
    group = FirmwareTwinGroup(twins, channel=f"fast-{uuid.uuid4().hex}", plant=adapter)
    return group, plant


def _command(k: int, i: int) -> bytes:
    return encode_command(
        AK70,
        p_des_rad=0.4 * math.sin(k / 40.0) * i,
        v_des_rad_per_s=0.2 * math.cos(k / 40.0),
        kp_nm_per_rad=30.0 + 5.0 * i,
        kd_nms_per_rad=1.0,
        t_ff_nm=0.3 * math.sin(k / 7.0),
    ).data


@pytest.mark.parametrize("name", ["rigid", "elastic_backlash"])
def test_twin_group_hot_path_matches_the_reference_sub_steps(name: str) -> None:
    ref, ref_plant = _group(PARAMS[name], hot=False)
    hot, hot_plant = _group(PARAMS[name], hot=True)
    with ref, hot:
        for group in (ref, hot):
            group.handle(RawFrame(1, SpecialFrame.ENTER_MOTOR_MODE.data), 0.0)  # motor 2 stays off
        for k in range(500):  # 1 s at 500 Hz
            for group in (ref, hot):
                group.handle(RawFrame(1, _command(k, 1)), 0.0)
                if k == 100:
                    group.handle(RawFrame(2, SpecialFrame.ENTER_MOTOR_MODE.data), 0.0)
                if k >= 100:
                    group.handle(RawFrame(2, _command(k, 2)), 0.0)
                if k == 300:  # a saturated command: the law's clamp must match too
                    group.handle(RawFrame(2, SATURATING), 0.0)
                group.advance(0.002)
        assert hot.sim_time_s == ref.sim_time_s
        for i in (1, 2):
            a, b = ref.twins[i], hot.twins[i]
            assert b.state.q_rad == pytest.approx(a.state.q_rad, abs=TOL)
            assert b.state.qd_rad_per_s == pytest.approx(a.state.qd_rad_per_s, abs=TOL)
            assert b.state.tau_nm == pytest.approx(a.state.tau_nm, abs=TOL)
            assert b.temperature_c == pytest.approx(a.temperature_c, abs=TOL)
            assert a.temperature_c > a.config.ambient_c  # the thermal model ran
        assert np.allclose(_full_state(hot_plant), _full_state(ref_plant), rtol=0.0, atol=TOL)
        assert abs(ref.twins[2].state.qd_rad_per_s) > 0.01


def test_twin_group_uses_the_hot_path_only_where_it_exists(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[int] = []
    group, plant = _group(RIGID, hot=True)
    original = plant.advance

    def counting(law: PairTorqueLaw, *, steps: int, dt_s: float) -> MotorPair:
        calls.append(steps)
        return original(law, steps=steps, dt_s=dt_s)

    monkeypatch.setattr(plant, "advance", counting)
    with group:
        assert isinstance(plant, PairLawPlant)
        assert group.hot_path
        group.advance(0.002)
        assert calls == [20]  # one call for the whole advance
        group.hot_path = False  # the reference path, sub-step by sub-step
        group.advance(0.001)
        assert calls == [20]
        assert group.sim_time_s == pytest.approx(0.003)
    ref, _ = _group(RIGID, hot=False)
    with ref:  # a plant without the hot path
        ref.advance(0.001)
        assert ref.sim_time_s == pytest.approx(0.001)
