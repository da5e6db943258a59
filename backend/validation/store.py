"""The run folder: one validation run on disk (layer: backend validation, file I/O).

Layout::

    RUN_DIR/
      run.json                 protocol, rig, software, dates, status
      tests/<test_id>.json     spec, mapper prediction, per-stop averages, analysis, status
      tests/<test_id>.npz      raw samples (one row per control cycle of each stop's window)
      report/                  written by ``python -m backend.validation report``

A test whose JSON says ``"status": "complete"`` is never run again (resume skips it). Files are
written to a temporary name and renamed, so an interrupted write never leaves half a file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["RAW_COLUMNS", "RunStore"]

#: Columns of the raw-sample arrays (``samples`` in each test's NPZ).
RAW_COLUMNS = (
    "t_s",
    "stop_index",
    "s_carriage_m",
    "force_rig_x_n",
    "force_rig_y_n",
    "force_along_n",
    "q1_rad",
    "q2_rad",
    "tau1_nm",
    "tau2_nm",
)


def _clean(x: Any) -> Any:
    """JSON-safe: NaN/inf as None, numpy scalars and arrays as Python values."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        return _clean(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class RunStore:
    """Read and write one run folder.

    Args:
        root: the run folder (created on the first write).
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    @property
    def tests_dir(self) -> Path:
        """Where the per-test files live."""
        return self.root / "tests"

    def exists(self) -> bool:
        """Whether the folder holds a run."""
        return (self.root / "run.json").is_file()

    def write_run(self, data: dict[str, Any]) -> None:
        """Write ``run.json``."""
        self.root.mkdir(parents=True, exist_ok=True)
        _write_atomic(self.root / "run.json", json.dumps(_clean(data), indent=2).encode())

    def read_run(self) -> dict[str, Any]:
        """Read ``run.json``."""
        data: dict[str, Any] = json.loads((self.root / "run.json").read_text())
        return data

    def write_test(self, test_id: str, data: dict[str, Any], samples: NDArray[np.float64]) -> None:
        """Write one test's JSON and raw samples (shape (n, len(RAW_COLUMNS)))."""
        self.tests_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.tests_dir / f"{test_id}.tmp.npz"
        np.savez_compressed(tmp, samples=samples, columns=np.array(RAW_COLUMNS))
        os.replace(tmp, self.tests_dir / f"{test_id}.npz")
        body = json.dumps(_clean(data), indent=1).encode()
        _write_atomic(self.tests_dir / f"{test_id}.json", body)

    def read_test(self, test_id: str) -> dict[str, Any] | None:
        """One test's JSON, or ``None`` if it was not written."""
        path = self.tests_dir / f"{test_id}.json"
        if not path.is_file():
            return None
        data: dict[str, Any] = json.loads(path.read_text())
        return data

    def read_samples(self, test_id: str) -> NDArray[np.float64] | None:
        """One test's raw samples, or ``None``."""
        path = self.tests_dir / f"{test_id}.npz"
        if not path.is_file():
            return None
        with np.load(path) as npz:
            return np.asarray(npz["samples"], dtype=np.float64)

    def completed(self) -> set[str]:
        """IDs of the tests whose status is ``complete``."""
        done = set()
        if self.tests_dir.is_dir():
            for path in self.tests_dir.glob("*.json"):
                data = json.loads(path.read_text())
                if data.get("status") == "complete":
                    done.add(path.stem)
        return done
