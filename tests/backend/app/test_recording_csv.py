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
