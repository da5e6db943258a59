"""The printable progress report of a patient over a date range: HTML made here, rendered to
PDF by WeasyPrint (layer: backend app).

Contents: the patient's pseudonym code and the range; the prescriptions over time; the dose
(total, per exercise kind, per week, per session); the outcome measures with their trends over
the range's sessions, each with a small chart; the therapist's session notes (for the
patient's therapist only: researchers get the report without free text); the patient's
workspace limits. Every text from the database is escaped; the renderer fetches nothing (no
file, no network), so a note cannot pull a resource into the PDF.
"""

from __future__ import annotations

import datetime as dt
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import (
    Patient,
    PatientWorkspace,
    Prescription,
    SessionNote,
    SessionOutcome,
    TherapySession,
)
from backend.app.doses import in_range, patient_dose_json, session_day
from backend.app.outcome_measures import ENDED, session_summary, store_outcome
from backend.app.workspace import Region
from backend.outcomes import MEASURE_INFO, Measure, SessionSummary, progress, to_edge

__all__ = ["ReportInput", "ReportUnavailableError", "render_pdf", "report_html"]


class ReportUnavailableError(RuntimeError):
    """The PDF cannot be made on this machine (a system library is missing)."""


_KIND = {"reach": "Reaching", "trace": "Tracing a path", "free_exploration": "Free exploration"}
_METHOD = {"paper": "paper", "secant": "secant", "hybrid": "hybrid", "compensated": "compensated"}

# UCUM code -> (unit shown, factor from the service's unit, decimals): the dashboard's units.
_UNITS: dict[str, tuple[str, float, int]] = {
    "s": ("s", 1.0, 2),
    "m": ("mm", 1000.0, 1),
    "m/s": ("cm/s", 100.0, 1),
    "rad": ("°", 180.0 / math.pi, 1),
    "N": ("N", 1.0, 2),
    "cm2": ("cm²", 1.0, 1),
    "1": ("", 1.0, 2),
}


def _unit(ucum: str, name: str) -> tuple[str, float, int]:
    if ucum == "1" and name.endswith("_share"):
        return ("%", 100.0, 0)
    if ucum == "1" and name.startswith("n_"):
        return ("count", 1.0, 1)
    return _UNITS.get(ucum, (ucum, 1.0, 2))


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _minutes(seconds: float) -> str:
    """A duration for people: seconds under two minutes, else minutes."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


@dataclass(frozen=True, slots=True)
class ReportInput:
    """What the report is about: the patient, the inclusive range of days (UTC), whether the
    reader may see notes, who asked and when."""

    patient: Patient
    date_from: dt.date
    date_to: dt.date
    with_notes: bool
    requested_by: str
    generated_at: dt.datetime
    reach_m: float = 0.515
    """The arm's reach (l1 + l2), for drawing the recorded workspace to scale."""


def _sessions(db: Session, patient: Patient, r: ReportInput) -> list[TherapySession]:
    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id)
        .order_by(TherapySession.created_at)
    ).all()
    return [row for row in rows if in_range(row, r.date_from, r.date_to)]


def _prescriptions_html(db: Session, patient: Patient, r: ReportInput) -> str:
    rows = db.scalars(
        select(Prescription)
        .where(Prescription.patient_id == patient.id)
        .order_by(Prescription.version)
    ).all()
    shown = [rx for rx in rows if rx.created_at.astimezone(dt.UTC).date() <= r.date_to]
    if not shown:
        return "<p>No prescription saved up to the end of the range.</p>"
    body = []
    for rx in shown:
        q = rx.request
        if q.get("ellipse"):
            e = q["ellipse"]
            k = (
                f"ellipse {e['k_major_n_per_m']:.0f} × {e['k_minor_n_per_m']:.0f} N/m at "
                f"{math.degrees(e['angle_rad']):.0f}°"
            )
        else:
            k = f"{q.get('kx_n_per_m', 0):.0f} × {q.get('ky_n_per_m', 0):.0f} N/m"
        day = rx.created_at.astimezone(dt.UTC).date()
        before = " (before the range)" if day < r.date_from else ""
        body.append(
            f"<tr><td>v{rx.version}</td><td>{day.isoformat()}{before}</td><td>{_e(k)}</td>"
            f"<td>{_e(_METHOD.get(str(q.get('method')), q.get('method')))}</td>"
            f"<td>{_e(rx.status.value)}</td><td>{'yes' if rx.feasible else 'no'}</td></tr>"
        )
    return (
        "<table><thead><tr><th>Version</th><th>Saved</th><th>Stiffness</th><th>Method</th>"
        "<th>Status</th><th>Feasible</th></tr></thead><tbody>" + "".join(body) + "</tbody></table>"
    )


def _dose_html(dose: dict[str, Any]) -> str:
    t = dose["total"]
    parts = [
        "<p class='lead' id='dose-total'>"
        f"{len(dose['sessions'])} session(s): <b>{t['repetitions']} repetitions</b>, "
        f"exercise time {_minutes(t['exercise_time_s'])}, "
        f"moving {_minutes(t['active_time_s'])}, assisted {_minutes(t['assisted_time_s'])}.</p>"
    ]
    if dose["by_kind"]:
        parts.append(
            "<h3>Per exercise kind</h3><table><thead><tr><th>Exercise</th><th>Blocks</th>"
            "<th>Repetitions</th><th>Exercise time</th><th>Moving</th><th>Assisted</th></tr>"
            "</thead><tbody>"
            + "".join(
                f"<tr><td>{_e(_KIND.get(k['kind'], k['kind']))}</td><td>{k['runs']}</td>"
                f"<td>{k['repetitions']}</td><td>{_minutes(k['exercise_time_s'])}</td>"
                f"<td>{_minutes(k['active_time_s'])}</td><td>{_minutes(k['assisted_time_s'])}</td>"
                "</tr>"
                for k in dose["by_kind"]
            )
            + "</tbody></table>"
        )
    if dose["by_week"]:
        parts.append(
            "<h3>Per week</h3><table><thead><tr><th>Week of</th><th>Sessions</th>"
            "<th>Repetitions</th><th>Exercise time</th><th>Moving</th><th>Assisted</th></tr>"
            "</thead><tbody>"
            + "".join(
                f"<tr><td>{w['week_start']}</td><td>{w['sessions']}</td>"
                f"<td>{w['repetitions']}</td><td>{_minutes(w['exercise_time_s'])}</td>"
                f"<td>{_minutes(w['active_time_s'])}</td><td>{_minutes(w['assisted_time_s'])}</td>"
                "</tr>"
                for w in dose["by_week"]
            )
            + "</tbody></table>"
        )
    if dose["sessions"]:
        rows = []
        for s in dose["sessions"]:
            st = s["total"]
            rows.append(
                f"<tr><td>{s['started_at'].astimezone(dt.UTC):%Y-%m-%d %H:%M}</td>"
                f"<td>{_e(s['state'])}</td><td>{st['repetitions']}</td>"
                f"<td>{_minutes(st['active_time_s'])}</td>"
                f"<td>{_minutes(st['assisted_time_s'])}</td></tr>"
            )
        parts.append(
            "<h3>Per session</h3><table><thead><tr><th>Started (UTC)</th><th>Ended as</th>"
            "<th>Repetitions</th><th>Moving</th><th>Assisted</th></tr></thead><tbody>"
            + "".join(rows)
            + "</tbody></table>"
        )
    parts.append(f"<p class='small'>How the dose is counted: {_e(dose['method'])}</p>")
    return "".join(parts)


def _chart_svg(values: Sequence[float], slope: float | None, unit: str) -> str:
    """A small chart of a measure per session (points, and the trend line when there is one)."""
    w, h, pad = 220.0, 70.0, 8.0
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return ""
    lo, hi = min(finite), max(finite)
    span = max(hi - lo, 0.2 * abs(sum(finite) / len(finite)), 1e-9)
    mid = (hi + lo) / 2
    lo, hi = mid - span / 2, mid + span / 2
    n = len(values)

    def x(i: float) -> float:
        return pad + (w - 2 * pad) * (i / (n - 1) if n > 1 else 0.5)

    def y(v: float) -> float:
        return h - pad - (h - 2 * pad) * (v - lo) / (hi - lo)

    dots = "".join(
        f"<circle cx='{x(i):.1f}' cy='{y(v):.1f}' r='2.5' fill='#1f5fa8'/>"
        for i, v in enumerate(values)
        if math.isfinite(v)
    )
    line = ""
    if slope is not None and n > 1:
        mean_i = sum(i for i, v in enumerate(values) if math.isfinite(v)) / len(finite)
        mean_v = sum(finite) / len(finite)
        a, b = mean_v - slope * mean_i, mean_v + slope * (n - 1 - mean_i)
        line = (
            f"<line x1='{x(0):.1f}' y1='{y(a):.1f}' x2='{x(n - 1):.1f}' y2='{y(b):.1f}' "
            "stroke='#1f5fa8' stroke-dasharray='4 3'/>"
        )
    return (
        f"<svg width='{w:.0f}' height='{h:.0f}' viewBox='0 0 {w:.0f} {h:.0f}' "
        f"xmlns='http://www.w3.org/2000/svg' role='img' aria-label='{_e(unit)} per session'>"
        f"<rect x='0' y='0' width='{w:.0f}' height='{h:.0f}' fill='#f6f8fa'/>{line}{dots}</svg>"
    )


def _measures_html(
    database: Database, db: Session, patient: Patient, sessions: Sequence[TherapySession]
) -> str:
    summaries: list[SessionSummary] = []
    for row in sessions:
        if row.state not in ENDED:
            continue
        outcome = db.get(SessionOutcome, row.id) or store_outcome(database, row.id)
        if outcome is not None:
            summaries.append(session_summary(outcome, row, patient))
    if not summaries:
        return "<p>No measured session in this range.</p>"
    summaries.sort(key=lambda s: s.effective)
    rows = []
    for pr in progress(summaries):
        info = MEASURE_INFO[pr.measure]
        unit, factor, digits = _unit(info.ucum, info.edge_name)

        def show(
            v: float | None, m: Measure = pr.measure, f: float = factor, d: int = digits
        ) -> str:
            return "—" if v is None or not math.isfinite(v) else f"{to_edge(m, v) * f:.{d}f}"

        slope = None if pr.trend is None else to_edge(pr.measure, pr.trend.slope_per_session)
        slope_text = (
            "needs two sessions"
            if slope is None
            else f"{slope * factor:+.{digits + 1}f}{(' ' + unit) if unit else ''} per session"
        )
        # no direction for a slope that rounds to zero at the precision shown
        flat = slope is None or abs(slope * factor) < 0.5 * 10 ** -(digits + 1)
        label = "no change" if flat and slope is not None else ""
        if not flat:
            label = {True: "improving", False: "not improving", None: ""}[pr.improving]
            if pr.gain_with_more_help:
                label += " (with more help)"
        series = [
            to_edge(pr.measure, s.values[pr.measure]) * factor
            if pr.measure in s.values
            else math.nan
            for s in summaries
        ]
        chart = _chart_svg(series, None if slope is None else slope * factor, unit)
        n = pr.trend.n_sessions if pr.trend is not None else 1
        rows.append(
            f"<tr><td>{_e(info.display)}</td><td>{_e(unit or 'no unit')}</td>"
            f"<td>{show(pr.first)}</td><td>{show(pr.last)}</td><td>{_e(slope_text)}</td>"
            f"<td>{n}</td><td>{_e(label)}</td><td>{chart}</td></tr>"
        )
    return (
        f"<p>{len(summaries)} measured session(s); each measure's value per session, the "
        "least-squares trend per session (dashed) and its direction.</p>"
        "<table class='measures'><thead><tr><th>Measure</th><th>Unit</th><th>First</th>"
        "<th>Last</th><th>Trend</th><th>Sessions</th><th>Direction</th><th>Per session</th>"
        "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
    )


def _notes_html(db: Session, sessions: Sequence[TherapySession]) -> str:
    items = []
    for row in sessions:
        note = db.get(SessionNote, row.id)
        if note is None:
            continue
        when = (row.started_at or row.created_at).astimezone(dt.UTC)
        items.append(
            f"<div class='note'><div class='when'>{when:%Y-%m-%d %H:%M} UTC</div>"
            f"<div class='text'>{_e(note.text)}</div></div>"
        )
    return "".join(items) if items else "<p>No notes on the sessions of this range.</p>"


def _region_svg(polygon_m: Sequence[Sequence[float]], reach_m: float) -> str:
    """The recorded workspace on the table seen from above (shoulder at the bottom centre)."""
    w, h = 220.0, 130.0
    k = (w / 2 - 6) / reach_m
    pts = " ".join(f"{w / 2 + x * k:.1f},{h - 4 - y * k:.1f}" for x, y in polygon_m)
    return (
        f"<svg width='{w:.0f}' height='{h:.0f}' viewBox='0 0 {w:.0f} {h:.0f}' "
        "xmlns='http://www.w3.org/2000/svg' role='img' aria-label='recorded workspace'>"
        f"<rect width='{w:.0f}' height='{h:.0f}' fill='#f6f8fa'/>"
        f"<path d='M {w / 2 - reach_m * k:.1f} {h - 4:.1f} A {reach_m * k:.1f} {reach_m * k:.1f} "
        f"0 0 1 {w / 2 + reach_m * k:.1f} {h - 4:.1f}' fill='#e9ecef' stroke='#adb5bd'/>"
        f"<polygon points='{pts}' fill='#2b8a3e' fill-opacity='0.3' stroke='#2b8a3e'/>"
        f"<circle cx='{w / 2:.1f}' cy='{h - 4:.1f}' r='3' fill='#212529'/></svg>"
    )


def _recorded_html(db: Session, patient: Patient, reach_m: float) -> str:
    ws = db.scalars(
        select(PatientWorkspace)
        .where(PatientWorkspace.patient_id == patient.id)
        .order_by(PatientWorkspace.version.desc())
        .limit(1)
    ).first()
    if ws is None:
        return "<p>No workspace has been recorded by hand yet.</p>"
    area_cm2 = Region.of(ws.polygon_m).area_m2 * 1e4
    return (
        f"<p>Recorded workspace: version {ws.version} of {ws.created_at:%Y-%m-%d}, "
        f"{area_cm2:.0f} cm² from {ws.samples} hand positions (the hull of where the "
        f"patient's hand was guided).</p>{_region_svg(ws.polygon_m, reach_m)}"
    )


def _workspace_html(patient: Patient) -> str:
    lines = []
    if patient.q_min_rad is not None and patient.q_max_rad is not None:
        for i in (0, 1):
            lo, hi = math.degrees(patient.q_min_rad[i]), math.degrees(patient.q_max_rad[i])
            lines.append(f"<li>Joint {i + 1}: {lo:.0f}° to {hi:.0f}°</li>")
    if patient.k_max_n_per_m is not None:
        lines.append(f"<li>Largest stiffness: {patient.k_max_n_per_m:.0f} N/m</li>")
    if patient.force_max_n is not None:
        lines.append(f"<li>Largest force: {patient.force_max_n:.0f} N</li>")
    if not lines:
        return "<p>No workspace or limits recorded for this patient: the clinic's limits apply.</p>"
    return "<ul>" + "".join(lines) + "</ul>"


_CSS = """
@page { size: A4; margin: 18mm 16mm 18mm 16mm;
  @bottom-right { content: "page " counter(page) " of " counter(pages); font-size: 8pt;
    font-family: "DejaVu Sans", sans-serif; }
  @bottom-left { content: "Research use only, not a medical device"; font-size: 8pt;
    font-family: "DejaVu Sans", sans-serif; } }
body { font-family: "DejaVu Sans", "Liberation Sans", sans-serif; font-size: 9.5pt;
  color: #1b2430; }
h1 { font-size: 16pt; margin: 0 0 2mm; } h2 { font-size: 12pt; margin: 6mm 0 2mm;
  border-bottom: 1px solid #c9d1da; } h3 { font-size: 10pt; margin: 3mm 0 1mm; }
table { border-collapse: collapse; width: 100%; margin: 1mm 0 2mm; }
th, td { border-bottom: 1px solid #e3e8ee; padding: 1mm 1.5mm; text-align: left;
  vertical-align: middle; }
th { background: #eef2f6; font-weight: bold; }
.small { font-size: 8pt; color: #5b6877; } .lead { font-size: 10.5pt; }
.note { margin: 1.5mm 0; padding: 1.5mm 2mm; border-left: 2px solid #1f5fa8; background: #f6f8fa; }
.note .when { font-size: 8pt; color: #5b6877; } .note .text { white-space: pre-wrap; }
table.measures td { font-size: 8.5pt; } table.measures td:nth-child(5) { white-space: nowrap; }
"""


def report_html(database: Database, db: Session, r: ReportInput) -> str:
    """The report's HTML (module docstring)."""
    patient = r.patient
    sessions = _sessions(db, patient, r)
    dose = patient_dose_json(database, db, patient.id, r.date_from, r.date_to)
    side = patient.affected_side.value
    days = sorted({session_day(s) for s in sessions})
    notes = (
        f"<h2>Session notes</h2>{_notes_html(db, sessions)}"
        if r.with_notes
        else "<h2>Session notes</h2><p>Notes are shown to the patient's therapist only.</p>"
    )
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>Progress report {_e(patient.code)}</title><style>{_CSS}</style></head><body>"
        f"<h1>Progress report: patient {_e(patient.code)}</h1>"
        f"<p id='range'>Sessions from {r.date_from.isoformat()} to {r.date_to.isoformat()} "
        f"(UTC days): {len(sessions)} session(s) on {len(days)} day(s). Affected side: "
        f"{_e(side)}.</p>"
        f"<p class='small'>Made {r.generated_at.astimezone(dt.UTC):%Y-%m-%d %H:%M} UTC for "
        f"{_e(r.requested_by)}. Research use only — not a medical device.</p>"
        f"<h2>Prescriptions over time</h2>{_prescriptions_html(db, patient, r)}"
        f"<h2>Dose</h2>{_dose_html(dose)}"
        f"<h2>Measures and trends</h2>{_measures_html(database, db, patient, sessions)}"
        f"{notes}"
        f"<h2>Workspace and limits</h2>{_recorded_html(db, patient, r.reach_m)}"
        f"{_workspace_html(patient)}"
        "</body></html>"
    )


def render_pdf(document_html: str) -> bytes:
    """The PDF of ``document_html`` (WeasyPrint; nothing is fetched)."""
    # imported here: WeasyPrint's start-up (fonts, pango) is paid only when a report is asked
    try:
        from weasyprint import HTML
        from weasyprint.urls import URLFetcher
    except OSError as exc:  # WeasyPrint loads pango when imported
        raise ReportUnavailableError(
            "the PDF report cannot be made on this machine: the system's text layout library "
            "(pango) is missing; IT can install Debian's libpango-1.0-0 and libpangoft2-1.0-0 "
            "(see the README)"
        ) from exc

    class NoFetch(URLFetcher):  # type: ignore[misc]
        """Refuses every URL: the report is self-contained."""

        def fetch(self, url: str, headers: Any = None) -> Any:
            raise ValueError(f"the report fetches nothing ({url[:40]})")

    pdf = HTML(string=document_html, url_fetcher=NoFetch()).write_pdf()
    if not isinstance(pdf, bytes):  # without a target, write_pdf returns the bytes
        raise RuntimeError("WeasyPrint returned no PDF")
    return pdf
