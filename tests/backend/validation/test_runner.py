"""The runner on the simulated rig: the issue's acceptance criteria with a reduced protocol
(±30 mm in 10 mm steps, one cycle), cancellation to the safe state, resume, infeasible tests.

The full Table I protocol runs in ``benchmarks/validation.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.stiffness import Axis, Method
from backend.validation.analysis import fit_quadratic
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.protocol import ValidationProtocol
from backend.validation.rig import SimRig
from backend.validation.runner import (
    Progress,
    RunResult,
    RunStatus,
    TestStatus,
    load_run,
    run_protocol,
)
from backend.validation.store import RAW_COLUMNS

POSES = ((0.0, 0.0), (math.radians(30.0), math.radians(30.0)))
FAST = {
    "range_m": 0.030,
    "step_m": 0.010,
    "cycles": 1,
    "settle_s": 0.06,
    "sample_s": 0.02,
    "carriage_speed_m_per_s": 0.060,
    "ramp_s": 0.2,
}


def _run(preset: SimPreset, protocol: ValidationProtocol, **kwargs: object) -> RunResult:
    rig = SimRig(sim_rig_config(preset), description=preset.value)
    try:
        return run_protocol(protocol, rig, **kwargs)  # type: ignore[arg-type]
    finally:
        rig.close()


@pytest.fixture(scope="module")
def ideal_paper() -> RunResult:
    p = ValidationProtocol(poses_rad=POSES, stiffnesses_n_per_m=(2000.0,), **FAST)  # type: ignore[arg-type]
    return _run(SimPreset.IDEAL, p)


@pytest.fixture(scope="module")
def ideal_hybrid() -> RunResult:
    p = ValidationProtocol(
        poses_rad=POSES,
        stiffnesses_n_per_m=(2000.0,),
        method=Method.HYBRID,
        **FAST,  # type: ignore[arg-type]
    )
    return _run(SimPreset.IDEAL, p)


def test_ideal_paper_plus_side_matches_designated_or_the_mappers_prediction(
    ideal_paper: RunResult,
) -> None:
    assert ideal_paper.status is RunStatus.COMPLETE
    assert len(ideal_paper.tests) == 4
    for t in ideal_paper.tests:
        assert t.analysis is not None
        k = t.spec.k_n_per_m
        predicted = t.mapping["profile"]["k_plus_n_per_m"]
        measured = t.analysis.plus.slope
        # the run goes through the firmware's quantised PD law and the plant: it must
        # reproduce the mapper's exact-kinematics force profile
        assert measured == pytest.approx(predicted, rel=0.02)
        if abs(predicted / k - 1.0) <= 0.02:
            assert measured == pytest.approx(k, rel=0.02), t.spec.test_id
        else:
            # (30°, 30°) along Y: the paper's mapping itself is ~4.6 % stiff on the + side
            assert t.spec.q0_rad == POSES[1]
            assert t.spec.axis is Axis.Y
            assert predicted / k == pytest.approx(1.046, abs=0.01)
        # a straight line, up to the mapping's own curvature (R² 0.998 at (30°, 30°) along Y)
        assert t.analysis.plus.r2 > 0.995


def test_ideal_paper_minus_side_matches_the_exact_kinematics_profile(
    ideal_paper: RunResult,
) -> None:
    for t in ideal_paper.tests:
        assert t.analysis is not None
        predicted = t.mapping["profile"]["k_minus_n_per_m"]
        assert t.analysis.minus.slope == pytest.approx(predicted, rel=0.02), t.spec.test_id
        # and the force at every stop follows the profile
        prof_s = np.asarray(t.mapping["profile"]["s_m"])
        prof_f = np.asarray(t.mapping["profile"]["force_along_n"])
        expected = np.interp(t.analysis.s_m, prof_s, prof_f)
        # abs: the wire's position quantum (25 rad / 65535) offsets p_des = q0 by up to
        # 1.9e-4 rad, i.e. up to Kp * 1.9e-4 rad of torque (~0.2 N at the endpoint here)
        assert t.analysis.force_mean_n == pytest.approx(expected, rel=0.02, abs=0.5)
        assert abs(t.analysis.hysteresis_j) < 1e-3


def test_ideal_hybrid_is_within_2_percent_on_both_sides(ideal_hybrid: RunResult) -> None:
    assert ideal_hybrid.status is RunStatus.COMPLETE
    for t in ideal_hybrid.tests:
        assert t.analysis is not None
        k = t.spec.k_n_per_m
        assert t.analysis.plus.slope == pytest.approx(k, rel=0.02), t.spec.test_id
        assert t.analysis.minus.slope == pytest.approx(k, rel=0.02), t.spec.test_id


def test_nonideal_rig_shows_hysteresis_softening_and_curvature() -> None:
    ks = (500.0, 1250.0, 2000.0, 3000.0)
    p = ValidationProtocol(poses_rad=POSES[:1], axes=(Axis.X,), stiffnesses_n_per_m=ks, **FAST)  # type: ignore[arg-type]
    result = _run(SimPreset.NONIDEAL, p)
    assert result.status is RunStatus.COMPLETE
    k_exp = []
    for t in result.tests:
        assert t.analysis is not None
        assert t.analysis.hysteresis_plus_j > 0
        assert t.analysis.hysteresis_minus_j > 0
        assert t.analysis.plus.slope < t.spec.k_n_per_m
        assert t.analysis.minus.slope < t.spec.k_n_per_m
        k_exp.append(t.analysis.plus.slope)
    ratio = np.array(k_exp) / np.array(ks)
    assert np.all(np.diff(ratio) < 0)  # softer and softer relative to the designated value
    quad = fit_quadratic(np.array(ks), np.array(k_exp))
    assert quad.coefficients[0] < 0
    assert abs(quad.t_quadratic) > 3.0


def test_raw_samples_and_stop_averages_are_stored_and_reloaded(tmp_path: Path) -> None:
    p = ValidationProtocol(
        poses_rad=POSES[:1],
        axes=(Axis.Y,),
        stiffnesses_n_per_m=(1000.0,),
        **FAST,  # type: ignore[arg-type]
    )
    result = _run(SimPreset.IDEAL, p, run_dir=tmp_path, metadata={"software": "test"})
    meta, tests = load_run(tmp_path)
    assert meta["status"] == "complete"
    assert meta["software"] == {"software": "test"}
    assert meta["rig"]["description"] == "ideal"
    assert meta["rig"]["config"]["plant"]["pin_stiffness_n_per_m"] == 2e6
    (t,) = tests
    assert t.status is TestStatus.COMPLETE
    assert t.stop_s_m.size == len(p.stops())
    assert t.analysis is not None
    assert result.tests[0].analysis is not None
    assert t.analysis.plus.slope == result.tests[0].analysis.plus.slope
    with np.load(tmp_path / "tests" / f"{t.spec.test_id}.npz") as npz:
        assert tuple(npz["columns"]) == RAW_COLUMNS
        samples = npz["samples"]
    assert samples.shape == (len(p.stops()) * 10, len(RAW_COLUMNS))  # 20 ms at 500 Hz
    per_stop = [samples[samples[:, 1] == i, 5].mean() for i in range(len(p.stops()))]
    assert per_stop == pytest.approx(t.stop_force_n.tolist())


class _Recorder:
    def __init__(self, stop_after: int, *, interrupt: bool = False) -> None:
        self.events: list[Progress] = []
        self.stop_after = stop_after
        self.interrupt = interrupt
        self.cancelled = False

    def __call__(self, event: Progress) -> None:
        self.events.append(event)
        if len(self.events) >= self.stop_after:
            if self.interrupt:
                raise KeyboardInterrupt
            self.cancelled = True


TINY = ValidationProtocol(
    poses_rad=POSES[:1],
    axes=(Axis.X,),
    stiffnesses_n_per_m=(800.0, 1600.0),
    **{**FAST, "step_m": 0.03},  # type: ignore[arg-type]
)


@pytest.fixture
def rig() -> Iterator[SimRig]:
    r = SimRig(sim_rig_config(SimPreset.IDEAL))
    yield r
    r.close()


@pytest.mark.parametrize("interrupt", [False, True], ids=["cancel", "ctrl-c"])
def test_cancel_goes_to_the_safe_state_keeps_results_and_resumes(
    tmp_path: Path, rig: SimRig, interrupt: bool
) -> None:
    n_stops = len(TINY.stops())
    rec = _Recorder(n_stops + 2, interrupt=interrupt)  # in the middle of the second test
    first = run_protocol(TINY, rig, run_dir=tmp_path, progress=rec, cancel=lambda: rec.cancelled)
    assert first.status is RunStatus.CANCELLED
    assert [t.status for t in first.tests] == [TestStatus.COMPLETE, TestStatus.CANCELLED]
    # the safe state: motor mode exited, every gain and feed-forward zero
    for twin in rig.hw.twins.twins.values():
        assert not twin.in_motor_mode
        c = twin.command
        assert (c.kp_nm_per_rad, c.kd_nms_per_rad, c.t_ff_nm) == (0.0, 0.0, 0.0)
    assert not rig.actuator.moving
    assert load_run(tmp_path)[0]["status"] == "cancelled"
    events = rec.events
    assert events[0].stops_total == 2 * n_stops
    assert events[-1].test_position == 2
    assert events[-1].rig_time_s > 0
    assert events[-1].wall_time_s > 0

    second = run_protocol(TINY, rig, run_dir=tmp_path)
    assert second.status is RunStatus.COMPLETE
    assert second.skipped == (TINY.tests()[0].test_id,)
    assert [t.status for t in second.tests] == [TestStatus.COMPLETE] * 2
    third = run_protocol(TINY, rig, run_dir=tmp_path)
    assert len(third.skipped) == 2
    assert third.rig_time_s == 0.0


def test_resume_refuses_another_protocol(tmp_path: Path, rig: SimRig) -> None:
    one = ValidationProtocol(
        poses_rad=POSES[:1],
        axes=(Axis.X,),
        stiffnesses_n_per_m=(800.0,),
        **{**FAST, "step_m": 0.03},  # type: ignore[arg-type]
    )
    run_protocol(one, rig, run_dir=tmp_path, only=lambda t: False)
    with pytest.raises(ValueError, match="another protocol"):
        run_protocol(ValidationProtocol(), rig, run_dir=tmp_path)


def test_infeasible_prescriptions_are_recorded_not_run(rig: SimRig) -> None:
    # secant at (0°, 0°) along X asks joint 1 for a negative stiffness
    p = ValidationProtocol(
        poses_rad=POSES[:1],
        axes=(Axis.X,),
        stiffnesses_n_per_m=(1000.0,),
        method=Method.SECANT,
        **FAST,  # type: ignore[arg-type]
    )
    t0 = rig.now_s()
    result = run_protocol(p, rig)
    (t,) = result.tests
    assert t.status is TestStatus.INFEASIBLE
    assert "negative" in t.message
    assert result.status is RunStatus.INCOMPLETE
    assert rig.now_s() == t0


def test_warm_motors_cool_down_in_the_safe_state_before_a_test(rig: SimRig) -> None:
    p = ValidationProtocol(
        poses_rad=POSES[:1],
        axes=(Axis.X,),
        stiffnesses_n_per_m=(800.0,),
        cooldown_above_c=30.0,
        cooldown_to_c=29.0,
        **{**FAST, "step_m": 0.03},  # type: ignore[arg-type]
    )
    twin = rig.hw.twins.twins[2]
    # replies carry whole degrees: 29.6 °C reads 30; it reads 29 below 29.5 °C, which takes
    # 300 s * ln(4.6 / 4.5) = 6.6 s at the twin's cooling rate (ambient 25 °C)
    twin.temperature_c = 29.6
    result = run_protocol(p, rig)
    assert result.status is RunStatus.COMPLETE
    assert result.tests[0].rig_time_s > 6.5
    assert twin.temperature_c < 29.5
