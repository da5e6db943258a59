"""CSV export keeps the monotonic times exact (microseconds after days of uptime)."""

from __future__ import annotations

import numpy as np

from backend.app.recording import RECORDING_DTYPE, csv_header, csv_lines


def test_times_keep_microseconds_after_days_of_uptime() -> None:
    rows = np.zeros(2, dtype=RECORDING_DTYPE)
    t = 3 * 86_400.0 + 0.123456  # three days of uptime
    rows["t_monotonic_s"] = [t, t + 0.002]
    rows["t_cycle_start_s"] = [t - 0.000125, t + 0.001875]
    rows["cycle"] = [10, 11]
    header = csv_header().strip().split(",")
    lines = [
        dict(zip(header, line.split(","), strict=True)) for line in csv_lines(rows).splitlines()
    ]
    assert float(lines[0]["t_monotonic_s"]) == t
    assert float(lines[1]["t_monotonic_s"]) == t + 0.002
    assert float(lines[0]["t_cycle_start_s"]) == t - 0.000125
    assert [int(x["cycle"]) for x in lines] == [10, 11]


def test_chunks_of_the_layout_before_the_exercise_columns_still_decode() -> None:
    from backend.app import recording

    old = recording._LAYOUT_V1
    assert "trial_index" not in (old.names or ())
    rows = np.zeros(3, dtype=RECORDING_DTYPE)
    rows["t_monotonic_s"] = [1.0, 1.002, 1.004]
    rows["p_m"] = [[0.3, 0.2], [0.31, 0.2], [0.32, 0.21]]
    data = recording.encode_chunk(rows, layout=old)
    back = recording.decode_chunk(data, 3, recording._codec_id(old))
    np.testing.assert_array_equal(back["t_monotonic_s"], rows["t_monotonic_s"])
    np.testing.assert_allclose(back["p_m"], rows["p_m"], rtol=1e-6)
    assert list(back["trial_index"]) == [-1, -1, -1]
    assert np.isnan(back["p_ref_m"]).all()
    assert np.isnan(back["p_cue_m"]).all()
    assert list(back["k_scale"]) == [1.0, 1.0, 1.0]
    new = recording.decode_chunk(recording.encode_chunk(rows), 3)
    assert list(new["trial_index"]) == [0, 0, 0]  # this build's layout: stored as written


def test_a_chunk_of_an_unknown_layout_is_refused_not_misread() -> None:
    import pytest

    from backend.app import recording

    rows = np.zeros(2, dtype=RECORDING_DTYPE)
    with pytest.raises(ValueError, match="not one this build reads"):
        recording.decode_chunk(recording.encode_chunk(rows), 2, "f32-delta-shuffle-zstd/1;0")
