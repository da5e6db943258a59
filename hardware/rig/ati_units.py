"""ATI's unit names and their SI factors (layer: hardware, rig; pure, no I/O).

ATI's calibration files (``ForceUnits``, ``TorqueUnits``, ``DistUnits``, ``AngleUnits``) and the
Net F/T's configuration (``scfgfu``, ``scfgtu``) name units by strings. The spellings accepted
are those of ATI's own DAQ F/T C library (``ftconfig.c``: ``ForceConv``, ``TorqueConv``,
``DistConv``, ``AngleConv``) plus the hyphenated labels the Net F/T shows. Each factor turns
a value in the named unit into SI (N, N·m, m, rad): ``value_si = value * factor``.
"""

from __future__ import annotations

import math

__all__ = [
    "ANGLE_TO_RAD",
    "DISTANCE_TO_M",
    "FORCE_TO_N",
    "TORQUE_TO_NM",
    "si_factor",
]

_LBF_N = 4.4482216152605  # one pound-force in newtons (exact by definition of lbf)
_IN_M = 0.0254

FORCE_TO_N: dict[str, float] = {
    "N": 1.0,
    "kN": 1000.0,
    "lb": _LBF_N,
    "lbf": _LBF_N,
    "klb": 1000.0 * _LBF_N,
    "klbf": 1000.0 * _LBF_N,
    "kg": 9.80665,  # kilogram-force
    "kgf": 9.80665,
    "g": 9.80665e-3,  # gram-force
    "gf": 9.80665e-3,
}

TORQUE_TO_NM: dict[str, float] = {
    "N-m": 1.0,
    "Nm": 1.0,
    "N-mm": 1e-3,
    "Nmm": 1e-3,
    "kN-m": 1000.0,
    "kNm": 1000.0,
    "lbf-in": _LBF_N * _IN_M,
    "lb-in": _LBF_N * _IN_M,
    "in-lb": _LBF_N * _IN_M,
    "in-lbf": _LBF_N * _IN_M,
    "lbf-ft": _LBF_N * 12 * _IN_M,
    "lb-ft": _LBF_N * 12 * _IN_M,
    "ft-lb": _LBF_N * 12 * _IN_M,
    "ft-lbf": _LBF_N * 12 * _IN_M,
    "kg-cm": 9.80665e-2,
    "kgf-cm": 9.80665e-2,
    "kgcm": 9.80665e-2,
}

DISTANCE_TO_M: dict[str, float] = {
    "m": 1.0,
    "cm": 1e-2,
    "mm": 1e-3,
    "in": _IN_M,
    "ft": 12 * _IN_M,
}

ANGLE_TO_RAD: dict[str, float] = {
    "rad": 1.0,
    "radian": 1.0,
    "radians": 1.0,
    "deg": math.pi / 180,
    "degree": math.pi / 180,
    "degrees": math.pi / 180,
}


def si_factor(table: dict[str, float], unit: str, *, what: str) -> float:
    """The SI factor of ``unit`` in ``table``.

    Raises:
        ValueError: the unit is not one ATI uses (``what`` names the quantity in the message).
    """
    try:
        return table[unit.strip()]
    except KeyError:
        known = ", ".join(sorted(table))
        raise ValueError(f"unknown {what} unit {unit!r} (known: {known})") from None
