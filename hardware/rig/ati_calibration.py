"""An ATI F/T sensor's calibration file, and strain-gauge voltages to force and torque
(layer: hardware, rig; pure numpy + the XML parser, no device I/O).

ATI ships each DAQ-read transducer with an XML calibration file (``FT06147.cal``)::

    <FTSensor Serial="FT06147" BodyStyle="Gamma" NumGages="6" ...>
      <Calibration PartNumber="SI-130-10" ForceUnits="N" TorqueUnits="N-m" DistUnits="m"
                   OutputRange="20" OutputBipolar="True" ...>
        <Axis Name="Fx" values="..." max="130" scale="2.34"/>      (ATI's scaled matrix)
        <BasicTransform Dx="0" Dy="0" Dz="0.012" Rx="0" Ry="0" Rz="0"/>
        <UserAxis Name="Fx" values="g0 g1 g2 g3 g4 g5" max="130"/>  (one row per axis)
        ...
      </Calibration>
    </FTSensor>

What this module takes from it, as ATI's own DAQ F/T C library does (``ftconfig.c``):

- **The calibration matrix** C (6 axes × n gauges): the ``UserAxis`` rows where the file has
  them (newer files; ATI's note in the file: use these). ATI has already applied the
  ``BasicTransform`` to them (their torque rows include ``Dz``·force), so it is **not**
  applied again. Older files have only ``Axis`` rows: there the matrix is ``values / scale``,
  premultiplied by the tool transform of the ``BasicTransform`` (in ``DistUnits`` and
  ``AngleUnits``, default degrees).
- **Units**: the rows are converted to SI at load time (force rows to N per V, torque rows to
  N·m per V), so everything after loading is SI (:mod:`hardware.rig.ati_units`).
- **The gauge voltage limit** ``max_voltage_v``: the ``MaxVoltage`` attribute of the
  ``Calibration`` element where present, otherwise half the ``OutputRange`` for bipolar output
  (``OutputRange="20"``: ±10 V) or the whole range for unipolar. A gauge at or beyond it is
  saturated: the wrench is then unknown and :func:`voltages_to_wrench` refuses it.
- **Rated loads** (``max`` of each axis), in SI, for display and overload checks.

Then, for gauge voltages v (V) and the unloaded bias voltages b (V, the tare)::

    [Fx Fy Fz Tx Ty Tz] = C · (v − b)

optionally premultiplied by a user tool transform (:func:`tool_transform_matrix`: a frame at
offset d from the sensor origin, rotated by Rx, Ry, Rz; ATI's ``TTM``), e.g. to report the
wrench at the pin bearing instead of the sensor origin. Software temperature compensation
(``BiasSlope``/``GainSlope`` elements) is not applied: most DAQ sensors compensate in the
hardware (``HWTempComp="True"``); a file that needs it is refused with that reason.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.rig.ati_units import (
    ANGLE_TO_RAD,
    DISTANCE_TO_M,
    FORCE_TO_N,
    TORQUE_TO_NM,
    si_factor,
)
from hardware.rig.interfaces import RigError

FloatArray = NDArray[np.float64]

__all__ = [
    "AXES",
    "AtiCalibration",
    "CalibrationFileError",
    "SensorSaturatedError",
    "check_not_saturated",
    "load_ati_calibration",
    "mean_bias_v",
    "parse_ati_calibration",
    "tool_transform_matrix",
    "voltages_to_wrench",
]

AXES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


class CalibrationFileError(ValueError):
    """The calibration file is not one this module can use; the message says what is wrong."""


class SensorSaturatedError(RigError):
    """A gauge voltage reached the limit of its range: the wrench cannot be known."""


def _frozen(a: ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class AtiCalibration:
    """One calibration of one transducer, in SI (read-only arrays).

    Attributes:
        serial: the transducer's serial number (``FT06147``).
        part_number: the calibration's part number (``SI-130-10``).
        matrix_si: C, shape (6, n_gauges); rows Fx, Fy, Fz in N/V and Tx, Ty, Tz in N·m/V,
            sensor frame (the ``BasicTransform``'s, plus any user tool transform).
        rated_load_si: the rated load of each axis, shape (6,), N and N·m.
        max_voltage_v: the magnitude a gauge voltage must stay below, V.
        file_force_units: ``ForceUnits`` of the file (what ATI's tools would display).
        file_torque_units: ``TorqueUnits`` of the file.
    """

    serial: str
    part_number: str
    matrix_si: FloatArray
    rated_load_si: FloatArray
    max_voltage_v: float
    file_force_units: str
    file_torque_units: str

    @property
    def n_gauges(self) -> int:
        """Number of strain-gauge channels (columns of C)."""
        return int(self.matrix_si.shape[1])

    def with_tool_transform(
        self,
        *,
        d_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        r_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> AtiCalibration:
        """This calibration reporting the wrench in a tool frame (:func:`tool_transform_matrix`)."""
        ttm = tool_transform_matrix(d_m=d_m, r_rad=r_rad)
        return replace(self, matrix_si=_frozen(ttm @ self.matrix_si))


def tool_transform_matrix(
    *,
    d_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    r_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> FloatArray:
    """ATI's tool transform (``TTM`` of ``ftconfig.c``), in SI: the 6×6 matrix that maps a
    wrench at the sensor origin to the wrench in a frame translated by ``d_m`` (Dx, Dy, Dz, m)
    and rotated by ``r_rad`` (Rx, Ry, Rz, rad), as ATI defines them.

        >>> t = tool_transform_matrix(d_m=(0.0, 0.0, 0.5))
        >>> (t @ np.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.0])).tolist()   # Fy = 2 N, 0.5 m up
        [0.0, 2.0, 0.0, 1.0, 0.0, 0.0]
    """
    dx, dy, dz = d_m
    sx, cx = math.sin(r_rad[0]), math.cos(r_rad[0])
    sy, cy = math.sin(r_rad[1]), math.cos(r_rad[1])
    sz, cz = math.sin(r_rad[2]), math.cos(r_rad[2])
    r = np.array(
        [
            [cy * cz, sx * sy * cz + cx * sz, sx * sz - cx * sy * cz],
            [-cy * sz, -sx * sy * sz + cx * cz, sx * cz + cx * sy * sz],
            [sy, -sx * cy, cx * cy],
        ]
    )
    out = np.zeros((6, 6))
    out[:3, :3] = r
    out[3:, 3:] = r
    for i in range(3):
        out[3 + i, 0] = r[i, 2] * dy - r[i, 1] * dz
        out[3 + i, 1] = r[i, 0] * dz - r[i, 2] * dx
        out[3 + i, 2] = r[i, 1] * dx - r[i, 0] * dy
    return out


def _attr(elem: ET.Element, name: str, *, default: str | None = None) -> str:
    value = elem.get(name)
    if value is None or value.strip() == "":
        if default is None:
            raise CalibrationFileError(f"<{elem.tag}> has no {name} attribute")
        return default
    return value.strip()


def _number(elem: ET.Element, name: str, *, default: str | None = None) -> float:
    text = _attr(elem, name, default=default)
    try:
        value = float(text)
    except ValueError:
        raise CalibrationFileError(f"<{elem.tag}> {name}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise CalibrationFileError(f"<{elem.tag}> {name}={text!r} is not finite")
    return value


def _rows(calibration: ET.Element, tag: str, n_gauges: int) -> tuple[FloatArray, FloatArray]:
    """The rows of ``tag`` elements ordered Fx..Tz (values/scale) and their rated loads."""
    by_name: dict[str, ET.Element] = {}
    for elem in calibration.iter(tag):
        by_name[_attr(elem, "Name")] = elem
    missing = [a for a in AXES if a not in by_name]
    if missing:
        raise CalibrationFileError(f"no <{tag}> row for {', '.join(missing)}")
    rows, rated = [], []
    for axis in AXES:
        elem = by_name[axis]
        try:
            values = [float(v) for v in _attr(elem, "values").split()]
        except ValueError:
            raise CalibrationFileError(f"<{tag} Name={axis!r}> values are not numbers") from None
        if len(values) != n_gauges:
            raise CalibrationFileError(
                f"<{tag} Name={axis!r}> has {len(values)} values; NumGages says {n_gauges}"
            )
        scale = _number(elem, "scale", default="1") if tag == "Axis" else 1.0
        if scale == 0.0:
            raise CalibrationFileError(f"<{tag} Name={axis!r}> has scale 0")
        rows.append([v / scale for v in values])
        rated.append(_number(elem, "max", default="0"))
    return np.array(rows), np.array(rated)


def _max_voltage_v(calibration: ET.Element) -> float:
    if calibration.get("MaxVoltage") is not None:
        max_v = _number(calibration, "MaxVoltage")
    else:
        output_range = _number(calibration, "OutputRange", default="20")
        bipolar = _attr(calibration, "OutputBipolar", default="True").lower() == "true"
        max_v = output_range / 2 if bipolar else output_range
    if max_v <= 0:
        raise CalibrationFileError(f"the gauge voltage limit {max_v} V is not positive")
    return max_v


def parse_ati_calibration(xml_text: str, *, index: int = 1) -> AtiCalibration:
    """The ``index``-th (from 1, as ATI counts) calibration in a calibration file's text.

    Raises:
        CalibrationFileError: not an ATI calibration file, or one this module cannot use
            (the message names the element or attribute).
    """
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise CalibrationFileError(f"not an XML file: {exc}") from exc
    if root.tag != "FTSensor":
        raise CalibrationFileError(f"the root element is <{root.tag}>, not <FTSensor>")
    calibrations = root.findall("Calibration")
    if not 1 <= index <= len(calibrations):
        raise CalibrationFileError(
            f"calibration {index} asked for; the file has {len(calibrations)}"
        )
    cal = calibrations[index - 1]
    n_gauges = int(_number(root, "NumGages", default="6"))
    for tag in ("BiasSlope", "GainSlope"):
        if cal.find(tag) is not None:
            raise CalibrationFileError(
                f"the file needs software temperature compensation (<{tag}>), "
                "which this module does not apply"
            )
    force_units = _attr(cal, "ForceUnits")
    torque_units = _attr(cal, "TorqueUnits")
    f_si = si_factor(FORCE_TO_N, force_units, what="force")
    t_si = si_factor(TORQUE_TO_NM, torque_units, what="torque")
    to_si = np.array([f_si] * 3 + [t_si] * 3)

    if cal.find("UserAxis") is not None:
        # ATI's UserAxis rows already include the BasicTransform.
        matrix, rated = _rows(cal, "UserAxis", n_gauges)
        matrix_si = matrix * to_si[:, None]
    else:
        matrix, rated = _rows(cal, "Axis", n_gauges)
        matrix_si = matrix * to_si[:, None]
        basic = cal.find("BasicTransform")
        if basic is not None:
            dist = si_factor(DISTANCE_TO_M, _attr(cal, "DistUnits", default="m"), what="distance")
            angle_units = _attr(cal, "AngleUnits", default="degrees")
            angle = si_factor(ANGLE_TO_RAD, angle_units, what="angle")
            d = [_number(basic, k, default="0") * dist for k in ("Dx", "Dy", "Dz")]
            r = [_number(basic, k, default="0") * angle for k in ("Rx", "Ry", "Rz")]
            ttm = tool_transform_matrix(d_m=(d[0], d[1], d[2]), r_rad=(r[0], r[1], r[2]))
            matrix_si = ttm @ matrix_si
    return AtiCalibration(
        serial=_attr(root, "Serial", default=""),
        part_number=_attr(cal, "PartNumber", default=""),
        matrix_si=_frozen(matrix_si),
        rated_load_si=_frozen(rated * to_si),
        max_voltage_v=_max_voltage_v(cal),
        file_force_units=force_units,
        file_torque_units=torque_units,
    )


def load_ati_calibration(path: str | Path, *, index: int = 1) -> AtiCalibration:
    """:func:`parse_ati_calibration` of the file at ``path``.

    Raises:
        FileNotFoundError: no such file.
        CalibrationFileError: see :func:`parse_ati_calibration` (the message names the file).
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8-sig")
    try:
        return parse_ati_calibration(text, index=index)
    except CalibrationFileError as exc:
        raise CalibrationFileError(f"{p}: {exc}") from exc


def _voltages(v: ArrayLike, n_gauges: int, what: str) -> FloatArray:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (n_gauges,):
        raise ValueError(f"{what} must have shape ({n_gauges},), not {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr


def check_not_saturated(cal: AtiCalibration, samples_v: ArrayLike) -> None:
    """Refuse gauge voltages at or beyond the calibration's limit.

    Args:
        cal: the calibration.
        samples_v: gauge voltages, shape (n_gauges,) or (n_samples, n_gauges), V.

    Raises:
        SensorSaturatedError: some gauge reached ``cal.max_voltage_v`` (named in the message).
    """
    arr = np.atleast_2d(np.asarray(samples_v, dtype=np.float64))
    peak = np.max(np.abs(arr), axis=0)
    saturated = np.flatnonzero(peak >= cal.max_voltage_v)
    if saturated.size:
        gauges = ", ".join(f"G{i} at {peak[i]:.3f} V" for i in saturated)
        raise SensorSaturatedError(
            f"F/T sensor {cal.serial or '(no serial)'} saturated ({gauges}; the limit is "
            f"±{cal.max_voltage_v:g} V): the load is beyond the range of the sensor"
        )


def voltages_to_wrench(
    cal: AtiCalibration, voltages_v: ArrayLike, *, bias_v: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """(force_n (3,), torque_nm (3,)) = C · (v − b), sensor (or tool) frame.

    Args:
        cal: the calibration.
        voltages_v: the gauge voltages, shape (n_gauges,), V.
        bias_v: the unloaded gauge voltages (the tare), shape (n_gauges,), V; none: zeros.

    Raises:
        ValueError: wrong shape or not finite.
        SensorSaturatedError: a gauge is at or beyond ``cal.max_voltage_v``.
    """
    v = _voltages(voltages_v, cal.n_gauges, "voltages_v")
    b = np.zeros(cal.n_gauges) if bias_v is None else _voltages(bias_v, cal.n_gauges, "bias_v")
    check_not_saturated(cal, v)
    w = cal.matrix_si @ (v - b)
    return _frozen(w[:3]), _frozen(w[3:])


def mean_bias_v(samples_v: ArrayLike, *, n_gauges: int) -> FloatArray:
    """The tare: the mean of unloaded gauge voltage samples, shape (n_samples, n_gauges), V.

    Raises:
        ValueError: no samples, wrong shape or not finite.
    """
    arr = np.asarray(samples_v, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != n_gauges or arr.shape[0] == 0:
        raise ValueError(f"samples_v must have shape (n >= 1, {n_gauges}), not {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("samples_v must be finite")
    return _frozen(arr.mean(axis=0))
