"""Identification and compensation on the non-ideal simulated rig, transmission drawn per
seed: the identification sees only what the rig measures (carriage, F/T sensor, the motors'
replies); the drawn parameters are read here only to judge it.

A reduced protocol keeps it short (5 mm steps, one cycle, the paper's settling times and
speed; one identification pose, which loads both joints); each seed covers one of the paper's
poses, both axes, and between them the ends of Table I's range (500 and 3000 N/m) on each
axis. The full grid is ``benchmarks/validation_compensated.py``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from backend.stiffness import Axis
from backend.stiffness.compensated import COMPENSATED, Transmission
from backend.validation.identification import (
    IdentificationError,
    IdentificationProtocol,
    IdentificationResult,
    identify_transmission,
)
from backend.validation.presets import SimPreset, drawn_nonideal_plant, sim_rig_config
from backend.validation.protocol import ValidationProtocol
from backend.validation.report import write_report
from backend.validation.rig import SimRig
from backend.validation.runner import RunResult, TestStatus, run_protocol
from backend.validation.transmission_file import (
    load_transmission,
    save_transmission,
    transmission_file,
)

#: The simulated time is fixed (about 30 s per seed); the wall time it takes is the machine's.
#: This is a guard against a hang, not a speed requirement.
pytestmark = pytest.mark.timeout(1800)

Q0 = (0.0, 0.0)
Q30 = (math.radians(30.0), math.radians(30.0))
IDENT = IdentificationProtocol(poses_rad=(Q30,), amplitude_m=0.012, slow_speed_m_per_s=0.025)
#: the designated stiffnesses; 4500 N/m is beyond what the motors can compensate
KS = (500.0, 3000.0, 4500.0)
REDUCED = {"step_m": 0.005, "cycles": 1}
#: per seed: the pose, and the stiffness run on each axis
SEEDS = {1: (Q0, {Axis.X: 500.0, Axis.Y: 3000.0}), 2: (Q30, {Axis.X: 3000.0, Axis.Y: 500.0})}


@dataclasses.dataclass
class Identified:
    seed: int
    result: IdentificationResult
    transmission: Transmission
    root: Path


def _rig(seed: int) -> SimRig:
    # the same seed draws the same arm: each fixture mounts a fresh rig of it
    return SimRig(sim_rig_config(SimPreset.NONIDEAL_DRAWN, seed=seed), description="drawn")


@pytest.fixture(scope="module", params=sorted(SEEDS), ids=lambda s: f"seed{s}")
def identified(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Identified:
    seed = int(request.param)
    root = tmp_path_factory.mktemp(f"seed{seed}")
    rig = _rig(seed)
    try:
        result = identify_transmission(rig, IDENT)
    finally:
        rig.close()
    path = save_transmission(root / "transmission.json", transmission_file(result))
    return Identified(seed, result, load_transmission(path), root)


def _base(seed: int) -> ValidationProtocol:
    return ValidationProtocol(poses_rad=(SEEDS[seed][0],), stiffnesses_n_per_m=KS, **REDUCED)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def compensated(identified: Identified) -> RunResult:
    chosen = SEEDS[identified.seed][1]
    rig = _rig(identified.seed)
    try:
        return run_protocol(
            dataclasses.replace(_base(identified.seed), method=COMPENSATED),
            rig,
            run_dir=identified.root / "compensated",
            transmission=identified.transmission,
            only=lambda t: t.k_n_per_m in (chosen[t.axis], 4500.0),
        )
    finally:
        rig.close()


@pytest.fixture(scope="module")
def paper(identified: Identified) -> RunResult:
    chosen = SEEDS[identified.seed][1]
    rig = _rig(identified.seed)
    try:
        return run_protocol(
            dataclasses.replace(_base(identified.seed), stiffnesses_n_per_m=(3000.0,), step_m=0.01),
            rig,
            run_dir=identified.root / "paper",
            only=lambda t: chosen[t.axis] == 3000.0,
        )
    finally:
        rig.close()


def test_identification_finds_the_drawn_compliance_and_backlash(identified: Identified) -> None:
    truth = drawn_nonideal_plant(identified.seed)
    kt = truth.transmission_stiffness_nm_per_rad
    assert identified.transmission == identified.result.transmission  # the file round trip
    for i, fit in enumerate(identified.result.joints):
        link = (truth.geometry.l1_m, truth.geometry.l2_m)[i]
        # the pin bearing is in series: at links perpendicular it adds 1 / (k_pin l_i²)
        c_true = 1.0 / kt[i] + 1.0 / (truth.pin_stiffness_n_per_m * link**2)
        t = fit.transmission
        assert t.compliance_rad_per_nm == pytest.approx(c_true, rel=0.03), i
        assert t.backlash_rad == pytest.approx(truth.backlash_rad[i], rel=0.25, abs=5e-4), i
        assert t.coulomb_nm == pytest.approx(truth.coulomb_nm[i], rel=0.3), i
        assert fit.n_deflection > 100
        assert fit.n_friction > 100


def test_compensated_slopes_are_within_3_percent_of_designated_on_both_sides(
    compensated: RunResult,
) -> None:
    done = [t for t in compensated.tests if t.spec.k_n_per_m <= 3000.0]
    assert sorted(t.spec.k_n_per_m for t in done) == [500.0, 3000.0]  # one on each axis
    assert {t.spec.axis for t in done} == {Axis.X, Axis.Y}
    for t in done:
        assert t.status is TestStatus.COMPLETE, t.message
        assert t.analysis is not None
        k = t.spec.k_n_per_m
        assert t.analysis.plus.slope == pytest.approx(k, rel=0.03), t.spec.test_id
        assert t.analysis.minus.slope == pytest.approx(k, rel=0.03), t.spec.test_id


def test_uncompensated_paper_is_far_softer_on_the_same_rig(paper: RunResult) -> None:
    assert len(paper.tests) == 1
    for t in paper.tests:
        assert t.analysis is not None
        ratio = t.analysis.plus.slope / t.spec.k_n_per_m
        assert 0.6 < ratio < 0.9, t.spec.test_id


def test_compensation_beyond_the_motor_is_reported_not_run(compensated: RunResult) -> None:
    beyond = [t for t in compensated.tests if t.spec.k_n_per_m == 4500.0]
    assert len(beyond) == 2
    for t in beyond:
        assert t.status is TestStatus.INFEASIBLE
        assert "through its transmission" in t.message
        assert "above the limit" in t.message
        assert t.stop_s_m.size == 0


def test_report_compares_the_methods_and_shows_the_identification(
    identified: Identified, compensated: RunResult, paper: RunResult
) -> None:
    assert compensated.run_dir is not None
    assert paper.run_dir is not None
    index = write_report(compensated.run_dir, compare=[paper.run_dir], map_step_deg=6.0)
    page = index.read_text(encoding="utf-8")
    assert "Methods compared on the same rig" in page
    assert "Identified transmission (compensated method)" in page
    assert "± within 3 % of designated" in page
    assert "paper, secant: + within 2 % of the mapper's exact prediction" in page
    assert "through its transmission" in page  # the infeasible test's reason
    assert ">yes<" in page  # compensated meets it, paper does not
    assert ">no<" in page
    assert "-0.00" not in page
    assert "−0.00" not in page


def test_identification_without_load_on_a_joint_is_an_error() -> None:
    # at (0°, 0°) a push along X turns joint 2 only: joint 1 is never loaded
    rig = SimRig(sim_rig_config(SimPreset.NONIDEAL_DRAWN, seed=3))
    try:
        protocol = dataclasses.replace(IDENT, poses_rad=(Q0,), axes=(Axis.X,))
        with pytest.raises(IdentificationError, match="joint 1"):
            identify_transmission(rig, protocol)
        assert np.all([not t.in_motor_mode for t in rig.hw.twins.twins.values()])
    finally:
        rig.close()
