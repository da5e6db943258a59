"""Progress over sessions: trends with assistance beside them, CSV, FHIR R4 bundle."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from backend.outcomes import (
    LOCAL_CODE_SYSTEM,
    MEASURE_INFO,
    UCUM_SYSTEM,
    Measure,
    SessionSummary,
    TrendLabel,
    fhir_bundle,
    linear_trend,
    progress,
    progress_csv,
    sessions_csv,
    values_from_bundle,
)

START = datetime(2025, 3, 3, 9, 30, tzinfo=UTC)
UCUM_UNITS = {"s", "m/s", "1", "m", "rad", "N", "cm2"}


def _summary(k: int, *, mt_s: float, share: float, k_scale: float) -> SessionSummary:
    return SessionSummary(
        session_id=f"s-{k}",
        patient_id="p-7f3a",
        effective=START + timedelta(days=7 * k),
        values={
            Measure.MOVEMENT_TIME: mt_s,
            Measure.WORKSPACE_AREA: 0.01 + 0.001 * k,
            Measure.ASSISTED_SHARE: share,
            Measure.SPARC: -1.6 + 0.05 * k,
            Measure.LDLJ: math.inf,  # a jerk-free session value is not exported
        },
        mean_k_scale=k_scale,
        exercise="centre-out",
        method="segmentation v1, measures v1",
    )


def test_linear_trend() -> None:
    trend = linear_trend([0, 1, 2, 3], [2.0, 1.8, 1.6, 1.4])
    assert trend is not None
    assert trend.slope_per_session == pytest.approx(-0.2)
    assert trend.intercept == pytest.approx(2.0)
    assert linear_trend([0], [1.0]) is None


def test_the_slope_has_a_95_percent_interval() -> None:
    """Worked by hand: slope 0.8, residual variance 3.6 / 3, standard error sqrt(1.2 / 10),
    t(0.975; 3) = 3.182."""
    trend = linear_trend([0, 1, 2, 3, 4], [1.0, 3.0, 2.0, 5.0, 4.0])
    assert trend is not None
    assert trend.slope_per_session == pytest.approx(0.8)
    assert trend.slope_ci95_per_session is not None
    half = 3.182 * math.sqrt(1.2 / 10)
    assert trend.slope_ci95_per_session == pytest.approx((0.8 - half, 0.8 + half))
    assert not trend.significant
    two = linear_trend([0, 1], [1.0, 2.0])
    assert two is not None
    assert two.slope_ci95_per_session is None


def test_a_trend_is_named_only_with_five_sessions_and_a_clear_slope() -> None:
    # Three sessions falling steadily: too few to call it a trend.
    few = [_summary(k, mt_s=2.0 - 0.2 * k, share=0.3, k_scale=0.5) for k in range(3)]
    mt = {r.measure: r for r in progress(few)}[Measure.MOVEMENT_TIME]
    assert mt.label is TrendLabel.TOO_FEW_SESSIONS
    assert mt.improving is None
    # Five noisy sessions whose slope's interval includes 0: no clear change.
    noisy = [_summary(k, mt_s=v, share=0.3, k_scale=0.5)
             for k, v in enumerate([2.0, 1.6, 2.1, 1.7, 1.9])]  # fmt: skip
    mt = {r.measure: r for r in progress(noisy)}[Measure.MOVEMENT_TIME]
    assert mt.label is TrendLabel.NO_CLEAR_CHANGE
    assert mt.improving is None
    # Five sessions getting slower: named, the other way.
    slower = [_summary(k, mt_s=1.0 + 0.2 * k + 0.01 * (-1) ** k, share=0.3, k_scale=0.5)
              for k in range(5)]  # fmt: skip
    mt = {r.measure: r for r in progress(slower)}[Measure.MOVEMENT_TIME]
    assert mt.label is TrendLabel.GETTING_WORSE
    assert mt.improving is False


def test_progress_puts_assistance_beside_performance() -> None:
    # Movement time falls 0.2 s per session; assistance falls too: a real gain.
    less_help = [_summary(k, mt_s=2.0 - 0.2 * k, share=0.5 - 0.1 * k, k_scale=0.8 - 0.1 * k)
                 for k in range(6)]  # fmt: skip
    rows = {r.measure: r for r in progress(list(reversed(less_help)))}  # order by date
    mt = rows[Measure.MOVEMENT_TIME]
    assert mt.trend is not None
    assert mt.trend.slope_per_session == pytest.approx(-0.2)
    assert mt.first == 2.0
    assert mt.last == pytest.approx(1.0)
    assert mt.improving is True
    assert mt.label is TrendLabel.IMPROVING
    assert mt.gain_with_more_help is False
    assert mt.assisted_share_trend is not None
    assert mt.assisted_share_trend.slope_per_session == pytest.approx(-0.1)
    assert rows[Measure.SPARC].improving is True
    assert Measure.LDLJ not in rows  # only non-finite values
    # The same gain with rising assistance is flagged.
    more_help = [_summary(k, mt_s=2.0 - 0.2 * k, share=0.2 + 0.1 * k, k_scale=0.5)
                 for k in range(6)]  # fmt: skip
    assert {r.measure: r for r in progress(more_help)}[Measure.MOVEMENT_TIME].gain_with_more_help


def test_sessions_csv_uses_export_units() -> None:
    text = sessions_csv([_summary(1, mt_s=1.5, share=0.25, k_scale=0.6)])
    (row,) = list(csv.DictReader(io.StringIO(text)))
    assert row["session_id"] == "s-1"
    assert float(row["movement_time_s"]) == 1.5
    assert float(row["workspace_area_cm2"]) == pytest.approx(110.0)
    assert float(row["mean_k_scale"]) == 0.6
    assert row["ldlj"] == ""
    assert row["reaction_time_s"] == ""
    assert datetime.fromisoformat(row["effective_datetime"]) == START + timedelta(days=7)
    rows = list(csv.DictReader(io.StringIO(progress_csv(progress([
        _summary(k, mt_s=2.0 - 0.2 * k, share=0.1, k_scale=0.5) for k in range(3)
    ])))))  # fmt: skip
    by_measure = {r["measure"]: r for r in rows}
    assert float(by_measure["movement_time_s"]["slope_per_session"]) == pytest.approx(-0.2)
    assert float(by_measure["workspace_area_cm2"]["slope_per_session"]) == pytest.approx(10.0)


def _check_observation(obs: dict[str, Any], summary: SessionSummary) -> None:
    """Structural validity of a FHIR R4 Observation as we emit it."""
    assert obs["resourceType"] == "Observation"
    assert obs["status"] in {"registered", "preliminary", "final", "amended"}
    assert obs["status"] == "final"
    assert re.fullmatch(r"[A-Za-z0-9\-.]{1,64}", obs["id"])
    coding = obs["code"]["coding"]
    assert coding
    assert all({"system", "code", "display"} <= set(c) for c in coding)
    assert any(c["system"] == LOCAL_CODE_SYSTEM for c in coding)
    assert obs["subject"] == {"reference": f"Patient/{summary.patient_id}"}
    effective = datetime.fromisoformat(obs["effectiveDateTime"])
    assert effective.tzinfo is not None
    assert effective == summary.effective
    q = obs["valueQuantity"]
    assert q["system"] == UCUM_SYSTEM
    assert q["code"] in UCUM_UNITS
    assert q["unit"] == q["code"]
    assert isinstance(q["value"], float)
    assert math.isfinite(q["value"])
    category = obs["category"][0]["coding"][0]
    assert category["system"] == "http://terminology.hl7.org/CodeSystem/observation-category"


def test_fhir_bundle_is_structurally_valid_and_round_trips() -> None:
    summary = _summary(2, mt_s=1.25, share=0.3, k_scale=0.7)
    bundle = json.loads(json.dumps(fhir_bundle(summary)))  # JSON-serialisable
    assert bundle["resourceType"] == "Bundle"
    assert bundle["type"] == "collection"
    entries = bundle["entry"]
    assert len(entries) == 4  # LDLJ (inf) omitted
    full_urls = [e["fullUrl"] for e in entries]
    assert len(set(full_urls)) == len(full_urls)
    for e in entries:
        assert e["fullUrl"] == f"urn:uuid:{e['resource']['id']}"
        _check_observation(e["resource"], summary)
    by_unit = {e["resource"]["code"]["coding"][0]["code"]: e["resource"]["valueQuantity"]
               for e in entries}  # fmt: skip
    assert by_unit["workspace-area"] == {
        "value": pytest.approx(120.0), "unit": "cm2", "system": UCUM_SYSTEM, "code": "cm2"
    }  # fmt: skip
    assert by_unit["movement-time"]["code"] == "s"
    back = values_from_bundle(bundle)
    expected = {m: v for m, v in summary.values.items() if math.isfinite(v)}
    assert back.keys() == expected.keys()
    for m, v in expected.items():
        assert back[m] == pytest.approx(v, rel=1e-12)
    assert fhir_bundle(summary) == fhir_bundle(summary)  # deterministic ids


def test_every_measure_has_a_ucum_unit_and_unique_code() -> None:
    assert set(MEASURE_INFO) == set(Measure)
    assert {i.ucum for i in MEASURE_INFO.values()} <= UCUM_UNITS
    assert len({i.edge_name for i in MEASURE_INFO.values()}) == len(Measure)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"patient_id": "Jane Doe"}, "not a valid FHIR id"),
        ({"effective": datetime(2025, 1, 1, 9, 0)}, "must be timezone-aware"),  # naive
        ({"session_id": ""}, "session_id must not be empty"),
    ],
)
def test_bad_summaries_are_refused(kwargs: dict[str, Any], message: str) -> None:
    base: dict[str, Any] = {"session_id": "s", "patient_id": "p-1", "effective": START}
    with pytest.raises(ValueError, match=message):
        SessionSummary(**(base | kwargs))
