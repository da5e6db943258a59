"""The per-cycle black-box record and its batcher (layer: backend control process, numpy).

Every cycle's state goes into one row of :data:`BLACKBOX_DTYPE` (SAFETY.md rule 10); the loop
publishes the rows in batches (a structured ``numpy`` array, every ``blackbox_period_s``) for
the service to persist with the session. Units are in the field names; angles in radians.
``t_monotonic_s`` is the time of the reading the cycle used, ``t_cycle_start_s`` when the cycle
started (its exchange follows within ``work_s``).
``mode`` is the index of the :class:`~backend.control.controllers.ControlMode` in declaration
order, ``action`` that of :class:`~backend.control.supervisor.Action`, ``fault_bits`` the
latched :class:`~backend.control.messages.FaultCode` bits, ``limit_bits`` the cycle's
:class:`~backend.control.supervisor.LimitFlag` bits.

Exercise columns (:data:`NO_EXERCISE_ROW` without one): ``p_ref_m`` the spring's reference
point the exercise commanded, ``p_cue_m`` what the patient was shown (target or moving cue;
NaN: nothing), ``k_scale`` the stiffness scale (1: the prescription as set), ``assisted`` the
reference led the patient, ``trial_index`` the current trial (-1: none).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["BLACKBOX_DTYPE", "NO_EXERCISE_ROW", "BlackBoxBatcher"]

BLACKBOX_DTYPE = np.dtype(
    [
        ("t_monotonic_s", "f8"),
        ("t_cycle_start_s", "f8"),
        ("cycle", "u8"),
        ("q_rad", "f8", (2,)),
        ("qd_rad_per_s", "f8", (2,)),
        ("tau_nm", "f8", (2,)),
        ("p_m", "f8", (2,)),
        ("pd_m_per_s", "f8", (2,)),
        ("force_n", "f8", (2,)),
        ("q_des_rad", "f8", (2,)),
        ("qd_des_rad_per_s", "f8", (2,)),
        ("kp_nm_per_rad", "f8", (2,)),
        ("kd_nms_per_rad", "f8", (2,)),
        ("tau_ff_nm", "f8", (2,)),
        ("mode", "u1"),
        ("action", "u1"),
        ("armed", "?"),
        ("calibrated", "?"),
        ("fresh", "?", (2,)),
        ("fault_bits", "u4"),
        ("limit_bits", "u2"),
        ("period_error_s", "f4"),
        ("work_s", "f4"),
        ("p_ref_m", "f8", (2,)),
        ("p_cue_m", "f8", (2,)),
        ("k_scale", "f4"),
        ("assisted", "?"),
        ("trial_index", "i2"),
    ]
)
"""One black-box row per control cycle."""

NO_EXERCISE_ROW: dict[str, float | tuple[float, float]] = {
    "p_ref_m": (np.nan, np.nan),
    "p_cue_m": (np.nan, np.nan),
    "k_scale": 1.0,
    "assisted": False,
    "trial_index": -1,
}
"""The exercise columns of a cycle without an exercise (and of recordings made before them)."""


class BlackBoxBatcher:
    """Collects rows into a preallocated buffer and hands out full batches.

    Args:
        capacity: rows per batch at most (a batch is flushed early when full).
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._buf: NDArray[np.void] = np.zeros(capacity, dtype=BLACKBOX_DTYPE)
        self._n = 0

    @property
    def full(self) -> bool:
        """Whether the buffer is full (flush before the next row)."""
        return self._n >= len(self._buf)

    def __len__(self) -> int:
        return self._n

    def next_row(self) -> np.void:
        """The next row to fill in (a view into the buffer).

        Raises:
            OverflowError: the buffer is full; :meth:`flush` first.
        """
        if self.full:
            raise OverflowError("black-box batch full: flush first")
        row: np.void = self._buf[self._n]
        self._n += 1
        return row

    def flush(self) -> NDArray[np.void]:
        """The rows collected since the last flush (a copy), and start a new batch."""
        out = self._buf[: self._n].copy()
        self._n = 0
        return out
