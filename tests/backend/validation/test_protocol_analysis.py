"""Protocol as data (Table I) and the force-displacement analysis on synthetic data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.stiffness import Axis, Method
from backend.validation.analysis import analyse_test, fit_line, fit_quadratic
from backend.validation.protocol import TABLE_I, TestSpec, ValidationProtocol


def test_table_i_has_the_papers_24_tests_in_order() -> None:
    tests = TABLE_I.tests()
    assert len(tests) == 24
    assert [t.number for t in tests] == list(range(1, 25))
    assert tests[0].test_id == "t01_q0-0_x_k500"
    assert tests[6].axis is Axis.Y
    assert tests[6].k_n_per_m == 500.0
    assert tests[12].q0_rad == pytest.approx((math.radians(30), math.radians(30)))
    assert tests[23].test_id == "t24_q30-30_y_k3000"
    assert all(t.k_other_n_per_m == t.k_n_per_m for t in tests)
    assert TABLE_I.method is Method.PAPER
    assert TABLE_I.displacement_vector_m(tests[6]) == (0.0, 0.030)


def test_stops_go_out_and_back_three_times() -> None:
    stops = TABLE_I.stops()
    assert len(stops) == 1 + 3 * 60
    s_mm = [round(s.s_m * 1000) for s in stops[:62]]
    assert s_mm[:3] == [0, 2, 4]
    assert s_mm[15:18] == [30, 28, 26]
    assert s_mm[30:33] == [0, -2, -4]
    assert s_mm[45:48] == [-30, -28, -26]
    assert s_mm[60:62] == [0, 2]
    assert [s.index for s in stops] == list(range(len(stops)))
    assert stops[15].branch == "out"
    assert stops[16].branch == "back"
    assert TABLE_I.path_s_m() == pytest.approx(np.arange(-15, 16) * 0.002)


def test_protocol_and_spec_roundtrip_through_json() -> None:
    p = ValidationProtocol(stiffnesses_n_per_m=(700.0,), method=Method.HYBRID, cycles=2)
    data = json.loads(json.dumps(p.to_json()))
    assert ValidationProtocol.from_json(data) == p
    spec = p.tests()[0]
    assert TestSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec
    with pytest.raises(ValueError, match="unknown"):
        ValidationProtocol.from_json({**data, "colour": "red"})


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"stiffnesses_n_per_m": ()}, "at least one pose, axis and stiffness"),
        ({"stiffnesses_n_per_m": (-1.0,)}, "stiffnesses must be positive"),
        ({"step_m": 0.007}, "whole number of steps"),
        ({"cycles": 0}, "cycles must be at least 1"),
        ({"sample_s": 0.001}, "at least one control period"),
        ({"predicted_displacement_m": 0.0}, "non-zero distance"),
    ],
)
def test_bad_protocols_are_refused(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ValidationProtocol(**changes)  # type: ignore[arg-type]


def _synthetic(k_plus: float, k_minus: float, friction_n: float) -> tuple[np.ndarray, ...]:
    stops = ValidationProtocol(cycles=2).stops()
    s = np.array([x.s_m for x in stops])
    br = np.array([x.branch for x in stops])
    f = np.where(s >= 0, k_plus * s, k_minus * s)
    # friction opposes the motion: the rig pushes harder going out than coming back
    f = f + np.where(br == "out", 1.0, -1.0) * friction_n * np.sign(s)
    return s, f, br


def test_slopes_on_each_side_and_no_hysteresis_for_a_spring() -> None:
    s, f, br = _synthetic(1000.0, 800.0, 0.0)
    a = analyse_test(s, f, br)
    assert a.plus.slope == pytest.approx(1000.0)
    assert a.minus.slope == pytest.approx(800.0)
    assert a.plus.r2 == pytest.approx(1.0)
    assert a.hysteresis_j == pytest.approx(0.0, abs=1e-12)
    assert a.s_m.size == 31


def test_hysteresis_is_the_area_between_out_and_back() -> None:
    s, f, br = _synthetic(1000.0, 1000.0, 1.5)
    a = analyse_test(s, f, br)
    # out - back = 3 N at 2 ... 28 mm, 0 where the branches meet (0 and 30 mm): trapezoids give
    # 3 N * 28 mm
    assert a.hysteresis_plus_j == pytest.approx(3.0 * 0.028, rel=1e-6)
    assert a.hysteresis_minus_j == pytest.approx(a.hysteresis_plus_j)
    assert a.force_out_n[-1] - a.force_back_n[-2] == pytest.approx(30.0 - 28.0 + 3.0)
    assert a.plus.slope == pytest.approx(1000.0, rel=0.05)
    assert a.plus.r2 < 1.0


def test_cycle_average_and_spread() -> None:
    s, f, br = _synthetic(1000.0, 1000.0, 0.0)
    noise = np.random.default_rng(0).normal(0.0, 0.1, s.shape)
    a = analyse_test(s, f + noise, br)
    assert np.nanmean(a.force_std_n) == pytest.approx(0.1, rel=0.5)
    assert a.plus.slope == pytest.approx(1000.0, rel=0.01)


def test_fits() -> None:
    x = np.array([0.0, 1.0, 2.0, np.nan])
    assert fit_line(x, 2 * x + 1).slope == pytest.approx(2.0)
    assert math.isnan(fit_line(np.array([1.0]), np.array([1.0])).slope)
    k = np.array([500.0, 1000, 1500, 2000, 2500, 3000])
    q = fit_quadratic(k, -1e-4 * k**2 + 0.9 * k + 10)
    assert q.coefficients == pytest.approx((-1e-4, 0.9, 10.0), rel=1e-6, abs=1e-6)
    noisy = fit_quadratic(k, 0.9 * k + np.random.default_rng(1).normal(0, 5, k.shape))
    assert abs(noisy.t_quadratic) < 5
    curved = fit_quadratic(k, k / (1 + k / 6000))
    assert curved.t_quadratic < -10
    assert curved.curvature_share(3000.0) > 0.05
    assert math.isnan(fit_quadratic(k[:3], k[:3]).stderr[0])
