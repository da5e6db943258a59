"""Per-patient progress over sessions: trends, CSV and FHIR R4 export (layer: backend outcomes).

Pure functions on ``SessionSummary`` values; no I/O (the service stores and serves the text).

* Trend: ordinary least-squares slope of a measure against the session index (0, 1, 2, ... in
  time order; a session without the measure leaves a gap, it does not shift later sessions),
  in SI units per session, with its 95 % confidence interval (Student's t, n − 2 degrees of
  freedom). A trend is *named* (improving / getting worse) only with at least
  ``MIN_TREND_SESSIONS`` sessions and an interval that excludes 0 (:data:`TREND_METHOD`);
  otherwise it is "no clear change" or "too few sessions". Every performance trend carries
  the assistance trends beside it (share of time assisted and mean stiffness scale), and
  ``gain_with_more_help`` flags a performance gain that came with rising assistance.
* CSV: one row per session, export units (workspace area in cm²), an empty cell where missing.
* FHIR R4: one Bundle (type ``collection``) per session with one Observation per measure:
  status ``final``, ``code`` in ``LOCAL_CODE_SYSTEM`` (plus LOINC when one is known),
  ``valueQuantity`` with UCUM units, ``subject`` the pseudonymous Patient reference,
  ``effectiveDateTime`` the session's start (with time zone). Resource ids are UUID v5 of the
  session and measure, so a re-export is identical.
"""

from __future__ import annotations

import csv
import enum
import io
import math
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np

from backend.outcomes.registry import (
    LOCAL_CODE_SYSTEM,
    LOINC_SYSTEM,
    MEASURE_INFO,
    UCUM_SYSTEM,
    Measure,
    from_edge,
    local_code,
    to_edge,
)
from backend.outcomes.session import SessionMeasures

#: FHIR id grammar (R4): the pseudonymous patient id must satisfy it.
_FHIR_ID = re.compile(r"^[A-Za-z0-9\-.]{1,64}$")
_OBSERVATION_CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
_UUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "urn:rehab-stiffness")


@dataclass(frozen=True, slots=True)
class SessionSummary:
    """What progress needs of one session.

    Attributes:
        session_id: the service's session id.
        patient_id: pseudonymous patient id (FHIR id grammar), never a name.
        effective: session start, timezone-aware.
        values: measure -> value in SI (``SessionMeasures.values()``).
        mean_k_scale: time-mean stiffness scale commanded by the exercise (assistance level,
            0..1), or None when not recorded.
        exercise: exercise name, for the record.
        method: parameter versions used ("segmentation v1, measures v1").
    """

    session_id: str
    patient_id: str
    effective: datetime
    values: Mapping[Measure, float] = field(default_factory=dict)
    mean_k_scale: float | None = None
    exercise: str = ""
    method: str = ""

    def __post_init__(self) -> None:
        if not _FHIR_ID.match(self.patient_id):
            raise ValueError(f"patient_id {self.patient_id!r} is not a valid FHIR id")
        if self.effective.tzinfo is None:
            raise ValueError("effective must be timezone-aware")
        if not self.session_id:
            raise ValueError("session_id must not be empty")

    @classmethod
    def from_measures(
        cls,
        measures: SessionMeasures,
        *,
        session_id: str,
        patient_id: str,
        effective: datetime,
        mean_k_scale: float | None = None,
        exercise: str = "",
    ) -> SessionSummary:
        """Summary of computed session measures."""
        return cls(
            session_id=session_id,
            patient_id=patient_id,
            effective=effective,
            values=measures.values(),
            mean_k_scale=mean_k_scale,
            exercise=exercise,
            method=(
                f"segmentation v{measures.segmentation_version}, "
                f"measures v{measures.measures_version}"
            ),
        )


MIN_TREND_SESSIONS = 5
"""Fewest sessions for a trend to be named (a few sessions minutes apart are not a trend)."""

TREND_METHOD = (
    "least-squares slope over the sessions in time order; named improving or getting worse "
    f"only with at least {MIN_TREND_SESSIONS} sessions and when the slope's 95 % confidence "
    "interval (Student's t) excludes 0"
)
"""How a trend label is decided, in words (the dashboard shows it)."""

# Two-sided 95 % quantiles of Student's t, t(0.975; df) for df = 1 ... 30 (standard tables);
# beyond, the value at the lower end of each band (a little wide, never too narrow).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
         2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
         2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def t975(df: int) -> float:
    """t(0.975; ``df``) for ``df`` >= 1 (a conservative band value above 30)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    if df <= 40:
        return 2.042
    if df <= 60:
        return 2.021
    if df <= 120:
        return 2.000
    return 1.980


class TrendLabel(enum.StrEnum):
    """What a trend says, by :data:`TREND_METHOD`."""

    IMPROVING = "improving"
    GETTING_WORSE = "getting worse"
    NO_CLEAR_CHANGE = "no clear change"
    TOO_FEW_SESSIONS = "too few sessions"
    NO_DIRECTION = "no better direction"


@dataclass(frozen=True, slots=True)
class Trend:
    """Least-squares line value = intercept + slope * session_index (SI units).

    Attributes:
        slope_ci95_per_session: the slope's 95 % confidence interval (low, high), or None
            with fewer than three sessions (no residual degree of freedom).
    """

    slope_per_session: float
    intercept: float
    n_sessions: int
    slope_ci95_per_session: tuple[float, float] | None = None

    @property
    def significant(self) -> bool:
        """The 95 % interval excludes 0 (False without an interval)."""
        ci = self.slope_ci95_per_session
        return ci is not None and (ci[0] > 0.0 or ci[1] < 0.0)


@dataclass(frozen=True, slots=True)
class ProgressRow:
    """A measure's trend with the assistance trends beside it.

    Attributes:
        measure: the performance measure.
        trend: its trend, or None with fewer than two sessions.
        first / last: its value in the first and last session that has it (SI).
        assisted_share_trend: trend of the share of time assisted over the same sessions.
        k_scale_trend: trend of the mean stiffness scale over the same sessions.
        improving: the trend is named (:data:`TREND_METHOD`) and points in the measure's
            better direction; False when named and pointing the other way; None otherwise.
        label: the trend in words (:class:`TrendLabel`).
        gain_with_more_help: improving while an assistance trend rose.
    """

    measure: Measure
    trend: Trend | None
    first: float
    last: float
    assisted_share_trend: Trend | None
    k_scale_trend: Trend | None
    improving: bool | None
    gain_with_more_help: bool
    label: TrendLabel = TrendLabel.TOO_FEW_SESSIONS


def linear_trend(index: Sequence[int], values: Sequence[float]) -> Trend | None:
    """OLS slope and intercept of values against session indices, with the slope's 95 %
    confidence interval from three points on; None with < 2 points."""
    x = np.asarray(index, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    n = int(x.shape[0])
    if n < 2 or float(np.ptp(x)) == 0.0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    ci = None
    if n >= 3:
        residual = y - (intercept + slope * x)
        s2 = float(residual @ residual) / (n - 2)
        se = math.sqrt(s2 / float(((x - x.mean()) ** 2).sum()))
        half = t975(n - 2) * se
        ci = (float(slope) - half, float(slope) + half)
    return Trend(float(slope), float(intercept), n, ci)


def trend_label(trend: Trend | None, higher_is_better: bool | None) -> TrendLabel:
    """The label :data:`TREND_METHOD` gives ``trend``."""
    if trend is None or trend.n_sessions < MIN_TREND_SESSIONS:
        return TrendLabel.TOO_FEW_SESSIONS
    if higher_is_better is None:
        return TrendLabel.NO_DIRECTION
    if not trend.significant:
        return TrendLabel.NO_CLEAR_CHANGE
    return (
        TrendLabel.IMPROVING
        if (trend.slope_per_session > 0.0) == higher_is_better
        else TrendLabel.GETTING_WORSE
    )


def _ordered(summaries: Sequence[SessionSummary]) -> list[SessionSummary]:
    return sorted(summaries, key=lambda s: s.effective)


def _series(sessions: Sequence[SessionSummary], measure: Measure) -> tuple[list[int], list[float]]:
    pairs = [
        (i, s.values[measure])
        for i, s in enumerate(sessions)
        if measure in s.values and math.isfinite(s.values[measure])
    ]
    return [i for i, _ in pairs], [v for _, v in pairs]


def progress(summaries: Sequence[SessionSummary]) -> tuple[ProgressRow, ...]:
    """Trends of every measure present, in time order of the sessions (module docstring)."""
    sessions = _ordered(summaries)
    rows: list[ProgressRow] = []
    for measure in Measure:
        index, values = _series(sessions, measure)
        if not values:
            continue
        trend = linear_trend(index, values)
        share = [
            (i, sessions[i].values[Measure.ASSISTED_SHARE])
            for i in index
            if Measure.ASSISTED_SHARE in sessions[i].values
        ]
        k_scale = [(i, k) for i in index if (k := sessions[i].mean_k_scale) is not None]
        share_trend = linear_trend([i for i, _ in share], [v for _, v in share])
        k_trend = linear_trend([i for i, _ in k_scale], [v for _, v in k_scale])
        label = trend_label(trend, MEASURE_INFO[measure].higher_is_better)
        improving = {TrendLabel.IMPROVING: True, TrendLabel.GETTING_WORSE: False}.get(label)
        more_help = any(t is not None and t.slope_per_session > 0.0 for t in (share_trend, k_trend))
        rows.append(
            ProgressRow(
                measure=measure,
                trend=trend,
                first=values[0],
                last=values[-1],
                assisted_share_trend=share_trend,
                k_scale_trend=k_trend,
                improving=improving,
                gain_with_more_help=bool(improving) and more_help,
                label=label,
            )
        )
    return tuple(rows)


def _csv_number(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else repr(float(value))


def sessions_csv(summaries: Sequence[SessionSummary]) -> str:
    """CSV text, one row per session in time order; measure columns in export units."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    measures = list(Measure)
    writer.writerow(
        ["session_id", "patient_id", "effective_datetime", "exercise", "method", "mean_k_scale"]
        + [MEASURE_INFO[m].edge_name for m in measures]
    )
    for s in _ordered(summaries):
        writer.writerow(
            [s.session_id, s.patient_id, s.effective.isoformat(), s.exercise, s.method]
            + [_csv_number(s.mean_k_scale)]
            + [_csv_number(to_edge(m, s.values[m]) if m in s.values else None) for m in measures]
        )
    return out.getvalue()


def progress_csv(rows: Sequence[ProgressRow]) -> str:
    """CSV text of progress rows: slope per session in export units, assistance slopes beside."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        [
            "measure",
            "slope_per_session",
            "n_sessions",
            "first",
            "last",
            "assisted_share_slope_per_session",
            "mean_k_scale_slope_per_session",
            "improving",
            "gain_with_more_help",
        ]
    )
    for r in rows:
        writer.writerow(
            [
                MEASURE_INFO[r.measure].edge_name,
                _csv_number(
                    None if r.trend is None else to_edge(r.measure, r.trend.slope_per_session)
                ),
                "" if r.trend is None else r.trend.n_sessions,
                _csv_number(to_edge(r.measure, r.first)),
                _csv_number(to_edge(r.measure, r.last)),
                _csv_number(
                    None
                    if r.assisted_share_trend is None
                    else r.assisted_share_trend.slope_per_session
                ),
                _csv_number(None if r.k_scale_trend is None else r.k_scale_trend.slope_per_session),
                "" if r.improving is None else str(r.improving).lower(),
                str(r.gain_with_more_help).lower(),
            ]
        )
    return out.getvalue()


def _resource_uuid(*parts: str) -> str:
    return str(uuid.uuid5(_UUID_NAMESPACE, ":".join(parts)))


def observation(summary: SessionSummary, measure: Measure, value_si: float) -> dict[str, Any]:
    """One FHIR R4 Observation (JSON dict) of a session measure (module docstring)."""
    info = MEASURE_INFO[measure]
    coding = [{"system": LOCAL_CODE_SYSTEM, "code": local_code(measure), "display": info.display}]
    if info.loinc is not None:
        coding.insert(0, {"system": LOINC_SYSTEM, "code": info.loinc, "display": info.display})
    resource: dict[str, Any] = {
        "resourceType": "Observation",
        "id": _resource_uuid(summary.session_id, measure.value),
        "status": "final",
        "category": [
            {"coding": [{"system": _OBSERVATION_CATEGORY, "code": "exam", "display": "Exam"}]}
        ],
        "code": {"coding": coding, "text": info.display},
        "subject": {"reference": f"Patient/{summary.patient_id}"},
        "effectiveDateTime": summary.effective.isoformat(),
        "valueQuantity": {
            "value": to_edge(measure, value_si),
            "unit": info.ucum,
            "system": UCUM_SYSTEM,
            "code": info.ucum,
        },
    }
    if summary.method:
        resource["method"] = {"text": f"rehab-stiffness {summary.method}"}
    return resource


def fhir_bundle(summary: SessionSummary) -> dict[str, Any]:
    """A FHIR R4 Bundle (type collection) with one Observation per finite session measure."""
    entries = []
    for measure in Measure:
        value = summary.values.get(measure)
        if value is None or not math.isfinite(value):
            continue
        resource = observation(summary, measure, value)
        entries.append({"fullUrl": f"urn:uuid:{resource['id']}", "resource": resource})
    return {
        "resourceType": "Bundle",
        "id": _resource_uuid(summary.session_id),
        "type": "collection",
        "entry": entries,
    }


def values_from_bundle(bundle: Mapping[str, Any]) -> dict[Measure, float]:
    """Measure values (SI) read back from a bundle made by ``fhir_bundle``."""
    by_code = {local_code(m): m for m in Measure}
    out: dict[Measure, float] = {}
    for entry in bundle["entry"]:
        resource = entry["resource"]
        codes = [c["code"] for c in resource["code"]["coding"] if c["system"] == LOCAL_CODE_SYSTEM]
        measure = by_code[codes[0]]
        out[measure] = from_edge(measure, float(resource["valueQuantity"]["value"]))
    return out
