"""ATI Net F/T's RDT protocol: request and record bytes, and the device's count scaling
(layer: hardware, rig; pure, no I/O).

RDT ("Raw Data Transfer") is the Net F/T box's UDP interface, port 49152. All fields are
big-endian (network order), as in ATI's Net F/T manual and the ROS ``netft_rdt_driver``.

Request, 8 bytes, client → Net F/T::

    uint16 command_header = 0x1234
    uint16 command        (RdtCommand: 0x0000 stop, 0x0002 start real-time streaming, ...)
    uint32 sample_count   (records to send; 0 = until told to stop)

Record, 36 bytes, Net F/T → client (buffered modes pack several into one datagram)::

    uint32 rdt_sequence   one per record sent in this stream (detects lost/reordered datagrams)
    uint32 ft_sequence    the box's internal sample counter (advances even when nothing is sent)
    uint32 status         the box's system status word; 0 is healthy, bit 31 is set when it
                          reports a condition (its web page and manual decode the other bits)
    int32  Fx, Fy, Fz, Tx, Ty, Tz   counts

Counts become force and torque with the box's active configuration, which it serves over
HTTP as ``/netftapi2.xml``: ``cfgcpf`` counts per force unit, ``cfgcpt`` counts per torque
unit, ``scfgfu``/``scfgtu`` the units' names (:func:`parse_netftapi2`). This module turns
them into SI once (:class:`NetFtScaling`).

    >>> make_rdt_request(RdtCommand.START_REALTIME_STREAMING, 0).hex()
    '1234000200000000'
"""

from __future__ import annotations

import enum
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from hardware.rig.ati_units import FORCE_TO_N, TORQUE_TO_NM, si_factor

__all__ = [
    "RDT_HEADER",
    "RDT_PORT",
    "RDT_RECORD_SIZE",
    "RDT_REQUEST_SIZE",
    "STATUS_CONDITION_BIT",
    "NetFtScaling",
    "RdtCommand",
    "RdtRecord",
    "make_rdt_record",
    "make_rdt_request",
    "parse_netftapi2",
    "parse_rdt_records",
    "parse_rdt_request",
    "sequence_step",
]

RDT_PORT = 49152
RDT_HEADER = 0x1234
RDT_REQUEST_SIZE = 8
RDT_RECORD_SIZE = 36
STATUS_CONDITION_BIT = 0x8000_0000

_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">IIIiiiiii")


class RdtCommand(enum.IntEnum):
    """RDT request commands (ATI Net F/T manual)."""

    STOP_STREAMING = 0x0000
    START_REALTIME_STREAMING = 0x0002
    START_BUFFERED_STREAMING = 0x0003
    START_MULTIUNIT_STREAMING = 0x0004
    RESET_THRESHOLD_LATCH = 0x0041
    SET_SOFTWARE_BIAS = 0x0042


@dataclass(frozen=True, slots=True)
class RdtRecord:
    """One RDT record.

    Attributes:
        rdt_sequence: datagram sequence number of this stream (uint32, wraps).
        ft_sequence: the box's sample counter (uint32, wraps).
        status: the box's system status word (0: healthy).
        counts: (Fx, Fy, Fz, Tx, Ty, Tz) in counts (int32).
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


def make_rdt_request(command: RdtCommand, sample_count: int = 0) -> bytes:
    """The 8 request bytes.

    Raises:
        ValueError: ``sample_count`` outside uint32.
    """
    if not 0 <= sample_count <= 0xFFFF_FFFF:
        raise ValueError(f"sample_count must fit in uint32, not {sample_count}")
    return _REQUEST.pack(RDT_HEADER, int(command), sample_count)


def parse_rdt_request(data: bytes) -> tuple[int, int]:
    """(command, sample_count) of an 8-byte request (the emulator's side).

    Raises:
        ValueError: wrong length or header.
    """
    if len(data) != RDT_REQUEST_SIZE:
        raise ValueError(f"an RDT request has {RDT_REQUEST_SIZE} bytes, not {len(data)}")
    header, command, count = _REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise ValueError(f"RDT request header 0x{header:04x}, not 0x{RDT_HEADER:04x}")
    return command, count


def make_rdt_record(record: RdtRecord) -> bytes:
    """The 36 bytes of ``record`` (the emulator's side)."""
    return _RECORD.pack(record.rdt_sequence, record.ft_sequence, record.status, *record.counts)


def parse_rdt_records(data: bytes) -> list[RdtRecord]:
    """The records of one datagram (one, or several in the buffered modes).

    Raises:
        ValueError: empty, or not a whole number of 36-byte records.
    """
    if not data or len(data) % RDT_RECORD_SIZE:
        raise ValueError(f"an RDT datagram is a multiple of {RDT_RECORD_SIZE} bytes: {len(data)}")
    out = []
    for offset in range(0, len(data), RDT_RECORD_SIZE):
        rdt, ft, status, *counts = _RECORD.unpack_from(data, offset)
        c = tuple(counts)
        out.append(RdtRecord(rdt, ft, status, (c[0], c[1], c[2], c[3], c[4], c[5])))
    return out


def sequence_step(previous: int, current: int) -> int:
    """How far ``current`` is ahead of ``previous`` on the wrapping uint32 counter: 1 for the
    next record, > 1 after lost ones, ≤ 0 for a duplicate or one that arrived out of order.

        >>> sequence_step(0xFFFF_FFFF, 1)
        2
    """
    diff = (current - previous) & 0xFFFF_FFFF
    return diff - 0x1_0000_0000 if diff >= 0x8000_0000 else diff


@dataclass(frozen=True, slots=True)
class NetFtScaling:
    """Counts to SI, from the box's active configuration.

    Attributes:
        counts_per_force: ``cfgcpf``, counts per ``force_unit``.
        counts_per_torque: ``cfgcpt``, counts per ``torque_unit``.
        force_unit: ``scfgfu`` (e.g. ``"N"``, ``"lbf"``).
        torque_unit: ``scfgtu`` (e.g. ``"Nm"``, ``"N-mm"``).
    """

    counts_per_force: float
    counts_per_torque: float
    force_unit: str = "N"
    torque_unit: str = "Nm"

    def __post_init__(self) -> None:
        if not (self.counts_per_force > 0 and self.counts_per_torque > 0):
            raise ValueError(
                f"counts per force and torque must be positive, not "
                f"{self.counts_per_force} and {self.counts_per_torque}"
            )
        si_factor(FORCE_TO_N, self.force_unit, what="force")
        si_factor(TORQUE_TO_NM, self.torque_unit, what="torque")

    @property
    def newton_per_count(self) -> float:
        """N per force count."""
        return si_factor(FORCE_TO_N, self.force_unit, what="force") / self.counts_per_force

    @property
    def newton_metre_per_count(self) -> float:
        """N·m per torque count."""
        return si_factor(TORQUE_TO_NM, self.torque_unit, what="torque") / self.counts_per_torque


def parse_netftapi2(xml_text: str) -> NetFtScaling:
    """The scaling in the box's ``/netftapi2.xml`` (its active configuration).

    Raises:
        ValueError: not that document, or a field missing or invalid (named in the message).
    """
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise ValueError(f"the Net F/T configuration is not XML: {exc}") from exc

    def field(name: str) -> str:
        elem = root.find(name)
        if elem is None or not (elem.text or "").strip():
            raise ValueError(f"the Net F/T configuration has no <{name}>")
        return (elem.text or "").strip()

    def positive(name: str) -> float:
        text = field(name)
        try:
            value = float(text)
        except ValueError:
            raise ValueError(
                f"the Net F/T configuration's <{name}> {text!r} is no number"
            ) from None
        if not value > 0:
            raise ValueError(f"the Net F/T configuration's <{name}> {value} is not positive")
        return value

    return NetFtScaling(
        counts_per_force=positive("cfgcpf"),
        counts_per_torque=positive("cfgcpt"),
        force_unit=field("scfgfu"),
        torque_unit=field("scfgtu"),
    )
