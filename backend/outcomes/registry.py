"""The catalogue of outcome measures: names, units and codes (layer: backend outcomes).

One ``Measure`` per quantity; its value is the SI column / attribute name used in code (and the
attribute of ``MovementMeasures`` for per-movement measures). ``MEASURE_INFO`` gives what the
export edge needs: display text, the UCUM unit and SI-to-edge factor (only the workspace area
changes unit at the edge: m² in code, cm² in CSV and FHIR), and the code.

Codes: LOINC has no codes for robot-measured kinematic measures (as far as we could verify), so
every measure is coded in the local CodeSystem ``LOCAL_CODE_SYSTEM``; ``loinc`` is kept per
measure so a verified LOINC code can be added beside the local one without changing the export.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

#: Placeholder URI of the local CodeSystem for measures without a standard code.
LOCAL_CODE_SYSTEM = "urn:rehab-stiffness:measure"
LOINC_SYSTEM = "http://loinc.org"
UCUM_SYSTEM = "http://unitsofmeasure.org"


class Measure(StrEnum):
    """An outcome measure; the value is its SI name in code and CSV-in-SI."""

    MOVEMENT_TIME = "movement_time_s"
    REACTION_TIME = "reaction_time_s"
    PEAK_SPEED = "peak_speed_m_per_s"
    MEAN_SPEED = "mean_speed_m_per_s"
    N_SPEED_PEAKS = "n_speed_peaks"
    PATH_LENGTH_RATIO = "path_length_ratio"
    INITIAL_DIRECTION_ERROR = "initial_direction_error_rad"
    ENDPOINT_ERROR = "endpoint_error_m"
    MEAN_PATH_DEVIATION = "mean_path_deviation_m"
    MEAN_FORCE = "mean_force_n"
    PEAK_FORCE = "peak_force_n"
    SPARC = "sparc"
    LDLJ = "ldlj"
    ASSISTED_SHARE = "assisted_share"
    WORKSPACE_AREA = "workspace_area_m2"
    N_MOVEMENTS = "n_movements"


@dataclass(frozen=True, slots=True)
class MeasureInfo:
    """Export metadata of one measure.

    Attributes:
        display: human-readable name.
        edge_name: column name at the export edge (unit in the name).
        ucum: UCUM code of the exported unit.
        edge_per_si: exported value = SI value * edge_per_si.
        loinc: a verified LOINC code, or None.
        higher_is_better: the direction of improvement, or None when it has none.
    """

    display: str
    edge_name: str
    ucum: str
    edge_per_si: float
    loinc: str | None
    higher_is_better: bool | None


def _info(display: str, edge_name: str, ucum: str, better: bool | None) -> MeasureInfo:
    factor = 1.0e4 if ucum == "cm2" else 1.0
    return MeasureInfo(display, edge_name, ucum, factor, None, better)


MEASURE_INFO: dict[Measure, MeasureInfo] = {
    Measure.MOVEMENT_TIME: _info("Movement time", "movement_time_s", "s", False),
    Measure.REACTION_TIME: _info("Reaction time", "reaction_time_s", "s", False),
    Measure.PEAK_SPEED: _info("Peak speed", "peak_speed_m_per_s", "m/s", True),
    Measure.MEAN_SPEED: _info("Mean speed", "mean_speed_m_per_s", "m/s", True),
    Measure.N_SPEED_PEAKS: _info("Number of speed peaks", "n_speed_peaks", "1", False),
    Measure.PATH_LENGTH_RATIO: _info("Path length ratio", "path_length_ratio", "1", False),
    Measure.INITIAL_DIRECTION_ERROR: _info(
        "Initial direction error", "initial_direction_error_rad", "rad", False
    ),
    Measure.ENDPOINT_ERROR: _info("Endpoint error", "endpoint_error_m", "m", False),
    Measure.MEAN_PATH_DEVIATION: _info(
        "Mean deviation from the path", "mean_path_deviation_m", "m", False
    ),
    Measure.MEAN_FORCE: _info("Mean interaction force", "mean_force_n", "N", None),
    Measure.PEAK_FORCE: _info("Peak interaction force", "peak_force_n", "N", None),
    Measure.SPARC: _info("Smoothness, spectral arc length (SPARC)", "sparc", "1", True),
    Measure.LDLJ: _info("Smoothness, log dimensionless jerk (LDLJ)", "ldlj", "1", True),
    Measure.ASSISTED_SHARE: _info("Share of time assisted", "assisted_share", "1", False),
    Measure.WORKSPACE_AREA: _info("Workspace area", "workspace_area_cm2", "cm2", True),
    Measure.N_MOVEMENTS: _info("Number of movements", "n_movements", "1", None),
}

#: Measures computed per movement (attribute names of MovementMeasures), averaged per session.
PER_MOVEMENT: tuple[Measure, ...] = (
    Measure.MOVEMENT_TIME,
    Measure.REACTION_TIME,
    Measure.PEAK_SPEED,
    Measure.MEAN_SPEED,
    Measure.N_SPEED_PEAKS,
    Measure.PATH_LENGTH_RATIO,
    Measure.INITIAL_DIRECTION_ERROR,
    Measure.ENDPOINT_ERROR,
    Measure.MEAN_PATH_DEVIATION,
    Measure.MEAN_FORCE,
    Measure.PEAK_FORCE,
    Measure.SPARC,
    Measure.LDLJ,
)


def local_code(measure: Measure) -> str:
    """The measure's code in LOCAL_CODE_SYSTEM: its name in kebab case (``movement-time``)."""
    return measure.name.lower().replace("_", "-")


def to_edge(measure: Measure, value_si: float) -> float:
    """The SI value in the export unit of ``measure`` (cm² for the workspace area)."""
    return value_si * MEASURE_INFO[measure].edge_per_si


def from_edge(measure: Measure, value_edge: float) -> float:
    """The exported value back in SI."""
    return value_edge / MEASURE_INFO[measure].edge_per_si
