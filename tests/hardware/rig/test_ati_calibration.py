"""ATI calibration files to force and torque, on two synthetic files (``ati_files/``) whose results
are worked out by hand below."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hardware.rig.ati_calibration import (
    CalibrationFileError,
    SensorSaturatedError,
    load_ati_calibration,
    mean_bias_v,
    parse_ati_calibration,
    tool_transform_matrix,
    voltages_to_wrench,
)

DATA = Path(__file__).parent / "ati_files"
LBF_N = 4.4482216152605  # N per lbf

# The gauge voltages and the tare used with FT99001 (V), and their difference v − b.
V = [0.3, -0.2, 0.5, 0.1, 0.05, -0.25]
BIAS = [0.1, 0.1, 0.0, 0.0, 0.05, 0.0]  # v − b = [0.2, -0.3, 0.5, 0.1, 0.0, -0.25]


def test_user_axis_rows_in_file_units_become_si() -> None:
    cal = load_ati_calibration(DATA / "FT99001.cal")
    assert (cal.serial, cal.part_number) == ("FT99001", "SI-TEST-1")
    assert (cal.file_force_units, cal.file_torque_units) == ("lbf", "N-mm")
    assert cal.n_gauges == 6
    assert cal.max_voltage_v == 10.0  # OutputRange 20, bipolar: ±10 V
    # the first UserAxis row: 10 lbf/V on G0; the Tz row: 500 and 4000 N·mm/V
    assert cal.matrix_si[0].tolist() == pytest.approx([10 * LBF_N, 0, 0, 0, 0, 0], rel=1e-12)
    assert cal.matrix_si[5].tolist() == pytest.approx([0, 0, 0, 0.5, 0, 4.0], rel=1e-12)
    assert cal.rated_load_si.tolist() == pytest.approx(
        [65 * LBF_N, 65 * LBF_N, 200 * LBF_N, 5.0, 5.0, 5.0], rel=1e-12
    )


def test_voltages_minus_bias_through_the_user_matrix() -> None:
    cal = load_ati_calibration(DATA / "FT99001.cal")
    force_n, torque_nm = voltages_to_wrench(cal, V, bias_v=BIAS)
    # Fx = 10·0.2 = 2 lbf; Fy = 20·(−0.3) = −6 lbf; Fz = 0.2 − 0.3 + 30·0.5 = 14.9 lbf
    assert force_n.tolist() == pytest.approx(
        [8.896443230521, -26.689329691563, 66.27850206738145], rel=1e-12
    )
    # Tx = 1000·0.1 = 100 N·mm; Ty = 2000·0 = 0; Tz = 500·0.1 + 4000·(−0.25) = −950 N·mm.
    # The file's BasicTransform (Dz = 12 mm) is NOT applied again: UserAxis rows include it.
    assert torque_nm.tolist() == pytest.approx([0.1, 0.0, -0.95], rel=1e-12, abs=1e-15)
    assert not force_n.flags.writeable


def test_older_axis_rows_are_scaled_and_get_the_basic_transform() -> None:
    cal = load_ati_calibration(DATA / "FT99002.cal")
    assert cal.max_voltage_v == 5.0  # the explicit MaxVoltage
    # Axis/scale: diag(2, 3, 10, 2, 4, 5); v − b = [1, 2, 0.5, 0.1, 0.2, 0.3]
    force_n, torque_nm = voltages_to_wrench(cal, [1.0, 2.0, 0.5, 0.1, 0.2, 0.3])
    assert force_n.tolist() == pytest.approx([2.0, 6.0, 5.0], rel=1e-12)
    # Dz = 20 mm = 0.02 m: Tx' = 0.2 + 0.02·Fy = 0.32; Ty' = 0.8 − 0.02·Fx = 0.76; Tz' = 1.5
    assert torque_nm.tolist() == pytest.approx([0.32, 0.76, 1.5], rel=1e-12)
    assert cal.rated_load_si.tolist() == [80.0, 80.0, 240.0, 4.0, 4.0, 4.0]


def test_a_user_tool_transform_moves_and_turns_the_frame() -> None:
    cal = load_ati_calibration(DATA / "FT99002.cal")
    v = [1.0, 2.0, 0.5, 0.1, 0.2, 0.3]  # F = (2, 6, 5) N, T = (0.32, 0.76, 1.5) N·m
    up = cal.with_tool_transform(d_m=(0.0, 0.0, 0.1))
    force_n, torque_nm = voltages_to_wrench(up, v)
    assert force_n.tolist() == pytest.approx([2.0, 6.0, 5.0], rel=1e-12)
    # 0.1 m further up: Tx'' = 0.32 + 0.1·6 = 0.92; Ty'' = 0.76 − 0.1·2 = 0.56
    assert torque_nm.tolist() == pytest.approx([0.92, 0.56, 1.5], rel=1e-12)
    turned = cal.with_tool_transform(r_rad=(0.0, 0.0, math.pi / 2))
    force_n, torque_nm = voltages_to_wrench(turned, v)
    # a frame turned +90° about z sees (Fy, −Fx, Fz)
    assert force_n.tolist() == pytest.approx([6.0, -2.0, 5.0], abs=1e-12)
    assert torque_nm.tolist() == pytest.approx([0.76, -0.32, 1.5], abs=1e-12)


def test_tool_transform_of_nothing_is_the_identity() -> None:
    assert np.array_equal(tool_transform_matrix(), np.eye(6))


def test_a_saturated_gauge_is_refused_not_converted() -> None:
    cal = load_ati_calibration(DATA / "FT99002.cal")
    with pytest.raises(SensorSaturatedError, match=r"G2 at 5.000 V.*±5 V"):
        voltages_to_wrench(cal, [0.0, 0.0, -5.0, 0.0, 0.0, 0.0])
    voltages_to_wrench(cal, [0.0, 0.0, -4.999, 0.0, 0.0, 0.0])  # just inside: converted


def test_bias_is_the_mean_of_unloaded_samples() -> None:
    samples = [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.3, 0.2, 0.1, 0.0, -0.1, -0.2]]
    assert mean_bias_v(samples, n_gauges=6).tolist() == pytest.approx(
        [0.2, 0.2, 0.2, 0.2, 0.2, 0.2], rel=1e-12
    )
    with pytest.raises(ValueError, match="shape"):
        mean_bias_v([[0.1, 0.2]], n_gauges=6)


def test_wrong_voltage_vectors_are_refused() -> None:
    cal = load_ati_calibration(DATA / "FT99001.cal")
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        voltages_to_wrench(cal, [0.0] * 5)
    with pytest.raises(ValueError, match="finite"):
        voltages_to_wrench(cal, [0.0, math.nan, 0, 0, 0, 0])


def _cal_text(
    *, rows: str, extra: str = "", units: str = 'ForceUnits="N" TorqueUnits="N-m"'
) -> str:
    return (
        f'<FTSensor Serial="X" NumGages="6"><Calibration {units} OutputRange="20">'
        f"{rows}{extra}</Calibration></FTSensor>"
    )


ROWS = "".join(
    f'<UserAxis Name="{a}" values="1 0 0 0 0 0" max="1"/>'
    for a in ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
)


def test_files_that_cannot_be_used_say_why() -> None:
    with pytest.raises(CalibrationFileError, match="no <UserAxis> row for Tz"):
        parse_ati_calibration(_cal_text(rows=ROWS.rsplit("<UserAxis", 1)[0]))
    with pytest.raises(CalibrationFileError, match="temperature compensation"):
        parse_ati_calibration(_cal_text(rows=ROWS, extra='<BiasSlope values="0 0 0 0 0 0"/>'))
    with pytest.raises(ValueError, match="unknown force unit 'stone'"):
        parse_ati_calibration(_cal_text(rows=ROWS, units='ForceUnits="stone" TorqueUnits="N-m"'))
    with pytest.raises(CalibrationFileError, match="not <FTSensor>"):
        parse_ati_calibration("<Calibration/>")
    with pytest.raises(CalibrationFileError, match="has 5 values; NumGages says 6"):
        parse_ati_calibration(_cal_text(rows=ROWS.replace('"1 0 0 0 0 0"', '"1 0 0 0 0"', 1)))
    with pytest.raises(CalibrationFileError, match="calibration 2 asked for; the file has 1"):
        parse_ati_calibration(_cal_text(rows=ROWS), index=2)


def test_the_file_name_is_in_the_error(tmp_path: Path) -> None:
    bad = tmp_path / "broken.cal"
    bad.write_text("<FTSensor")
    with pytest.raises(CalibrationFileError, match=r"broken\.cal: not an XML file"):
        load_ati_calibration(bad)
