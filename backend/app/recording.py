"""Black-box recordings: the chunk codec, the chunker and the CSV export (layer: backend app).

A chunk holds about one second of control cycles (``chunk_period_s``). Codec ``f32-delta-
shuffle-zstd/1``: every column of the black-box record is stored on its own — the time and the
cycle counter exactly (float64, uint64), every other float as float32 — its bit pattern
delta-coded as unsigned integers (lossless), byte-shuffled, and the whole chunk compressed with
zstd. Decoding gives :data:`RECORDING_DTYPE` rows.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Iterator, Sequence

import numpy as np
import zstandard
from numpy.typing import NDArray

__all__ = [
    "CODEC",
    "CODEC_ID",
    "RECORDING_DTYPE",
    "Chunker",
    "csv_header",
    "csv_lines",
    "decode_chunk",
    "encode_chunk",
    "recording_dtype",
]

CODEC = "f32-delta-shuffle-zstd/1"
_EXACT = {"t_monotonic_s", "t_cycle_start_s", "cycle"}


def recording_dtype(source: np.dtype) -> np.dtype:
    """The stored dtype of a black-box dtype: float64 → float32 except the exact columns."""
    fields = []
    for name in source.names or ():
        sub = source.fields[name][0]  # type: ignore[index]
        base, shape = sub.base, sub.shape
        if base.kind == "f" and name not in _EXACT:
            base = np.dtype("f4")
        fields.append((name, base, shape) if shape else (name, base))
    return np.dtype(fields)


def _blackbox_dtype() -> np.dtype:
    from backend.control.blackbox import BLACKBOX_DTYPE

    return BLACKBOX_DTYPE


RECORDING_DTYPE = recording_dtype(_blackbox_dtype())
"""The dtype of decoded recording rows."""


def _codec_id(dtype: np.dtype) -> str:
    return f"{CODEC};{hashlib.sha256(str(dtype.descr).encode()).hexdigest()[:12]}"


CODEC_ID = _codec_id(RECORDING_DTYPE)
"""Stored with every chunk: the codec and a digest of the column layout (a chunk written with
an unknown black-box layout is refused on reading, never misread)."""

_LAYOUT_V1 = np.dtype(
    [
        (name, RECORDING_DTYPE.fields[name][0])  # type: ignore[index]
        for name in (RECORDING_DTYPE.names or ())
        if name not in ("p_ref_m", "p_cue_m", "k_scale", "assisted", "trial_index")
    ]
)
"""The layout before the exercise columns (recordings of earlier builds)."""

_LAYOUTS: dict[str, np.dtype] = {CODEC_ID: RECORDING_DTYPE, _codec_id(_LAYOUT_V1): _LAYOUT_V1}
"""Every layout this build reads; older ones decode with the missing columns at their
no-exercise values (``NO_EXERCISE_ROW``)."""

_UINT = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


def _columns(dtype: np.dtype) -> list[tuple[str, np.dtype, tuple[int, ...]]]:
    out = []
    for name in dtype.names or ():
        sub = dtype.fields[name][0]  # type: ignore[index]
        out.append((name, sub.base, sub.shape))
    return out


def encode_chunk(rows: NDArray[np.void], *, layout: np.dtype = RECORDING_DTYPE) -> bytes:
    """Compress black-box rows (any dtype with the layout's field names; ``layout`` other
    than this build's only to write test data of an older layout)."""
    stored = np.zeros(len(rows), dtype=layout)
    for name in layout.names or ():
        stored[name] = rows[name]
    n = len(stored)
    parts: list[bytes] = []
    for name, base, shape in _columns(layout):
        col = np.ascontiguousarray(stored[name]).reshape(n, -1) if shape else stored[name]
        col = np.ascontiguousarray(col).reshape(n, -1)
        u = col.view(_UINT[base.itemsize])
        d = np.diff(u, axis=0, prepend=np.zeros((1, u.shape[1]), dtype=u.dtype))
        parts.append(np.ascontiguousarray(d).view(np.uint8).reshape(n, -1).T.tobytes())
    return zstandard.ZstdCompressor(level=3).compress(b"".join(parts))


def decode_chunk(data: bytes, n_samples: int, codec: str = CODEC_ID) -> NDArray[np.void]:
    """The rows of an encoded chunk (RECORDING_DTYPE).

    Raises:
        ValueError: another codec or column layout, or not ``n_samples`` rows.
    """
    layout = _LAYOUTS.get(codec)
    if layout is None:
        raise ValueError(f"chunk codec {codec!r} is not one this build reads ({CODEC_ID!r})")
    try:
        raw = zstandard.ZstdDecompressor().decompress(data)
    except zstandard.ZstdError as exc:
        raise ValueError(f"corrupt chunk: {exc}") from exc
    if len(raw) != n_samples * layout.itemsize:
        raise ValueError(f"chunk size {len(raw)} does not match {n_samples} samples")
    out = np.zeros(n_samples, dtype=RECORDING_DTYPE)
    if layout is not RECORDING_DTYPE:
        from backend.control.blackbox import NO_EXERCISE_ROW

        for name, value in NO_EXERCISE_ROW.items():
            out[name] = value
    off = 0
    for name, base, shape in _columns(layout):
        width = int(np.prod(shape)) if shape else 1
        nbytes = n_samples * width * base.itemsize
        block = np.frombuffer(raw, dtype=np.uint8, count=nbytes, offset=off)
        off += nbytes
        u = (
            block.reshape(-1, n_samples)
            .T.copy()
            .view(_UINT[base.itemsize])
            .reshape(n_samples, width)
        )
        vals = np.cumsum(u, axis=0, dtype=u.dtype).view(base)
        out[name] = vals.reshape((n_samples, *shape)) if shape else vals.reshape(n_samples)
    return out


class Chunker:
    """Collects black-box batches and hands out chunks of about ``period_s`` of samples."""

    def __init__(self, period_s: float) -> None:
        self._period_s = period_s
        self._batches: list[NDArray[np.void]] = []
        self._t0: float | None = None
        self.next_seq = 0

    def add(self, batch: NDArray[np.void]) -> list[NDArray[np.void]]:
        """Add a batch; return every chunk that is now complete."""
        if len(batch) == 0:
            return []
        if self._t0 is None:
            self._t0 = float(batch["t_monotonic_s"][0])
        self._batches.append(batch)
        last = float(batch["t_monotonic_s"][-1])
        if last - self._t0 >= self._period_s * 0.999:
            return [self.flush()]
        return []

    def flush(self) -> NDArray[np.void]:
        """Everything collected so far as one chunk (may be empty)."""
        if not self._batches:
            return np.zeros(0, dtype=_blackbox_dtype())
        out = np.concatenate(self._batches)
        self._batches = []
        self._t0 = None
        return out


#: Monotonic times keep microseconds after days of uptime: all 17 significant digits.
_CSV_TIMES = ("t_monotonic_s", "t_cycle_start_s")


def csv_header() -> str:
    """The CSV header row (vector columns get _1, _2 suffixes: joint or axis)."""
    names: list[str] = []
    for name, _base, shape in _columns(RECORDING_DTYPE):
        if shape:
            names.extend(f"{name}_{i + 1}" for i in range(int(np.prod(shape))))
        else:
            names.append(name)
    return ",".join(names) + "\n"


def csv_lines(rows: NDArray[np.void]) -> str:
    """CSV text of decoded rows."""
    n = len(rows)
    cols: list[NDArray[np.generic]] = []
    fmts: list[str] = []
    for name, base, _shape in _columns(RECORDING_DTYPE):
        col = np.asarray(rows[name]).reshape(n, -1)
        for j in range(col.shape[1]):
            if base.kind == "f":
                cols.append(col[:, j].astype(np.float64))
                fmts.append("%.17g" if name in _CSV_TIMES else "%.7g")
            else:
                cols.append(col[:, j].astype(np.int64))
                fmts.append("%d")
    buf = io.StringIO()
    table = np.empty((n, len(cols)), dtype=object)
    for j, c in enumerate(cols):
        table[:, j] = c
    np.savetxt(buf, table, fmt=fmts, delimiter=",")
    return buf.getvalue()


def iter_csv(
    chunks: Sequence[tuple[bytes, int, str]] | Iterator[tuple[bytes, int, str]],
) -> Iterator[str]:
    """CSV text, header first, of encoded chunks ``(data, n_samples, codec)``."""
    yield csv_header()
    for data, n, codec in chunks:
        yield csv_lines(decode_chunk(data, n, codec))
