"""An ATI F/T sensor behind a Net F/T box, over RDT/UDP (layer: hardware, rig driver).

The box streams one 36-byte record per sample to the client that asked
(:mod:`hardware.rig.netft_rdt` has the bytes). UDP may lose, duplicate or reorder datagrams,
so the driver keeps count rather than trusting arrival order, as the ROS ``netft_rdt_driver``
does: a record whose ``rdt_sequence`` is not ahead of the last accepted one is dropped (and
counted), a gap counts the lost records, and a datagram of the wrong size is counted and
ignored. Each :meth:`NetFtSensor.read` returns the newest record that arrived since the
previous read (waiting up to ``reply_timeout_s`` for one): stale samples are never returned
twice, and a reader slower than the box's rate simply skips samples.

A record whose status word has bit 31 set (the box reports a condition: see its web page) is
refused with :class:`NetFtStatusError` naming the word; the driver never converts it.

Scaling comes from the box's own configuration (``/netftapi2.xml`` over HTTP,
:func:`read_netft_scaling`), so counts per force and torque are never guessed. There is one
stream owner per box: a second client's start request takes the stream away from the first.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import httpx
import numpy as np

from hardware.rig.interfaces import ForceTorqueSensor, RigError, RigProtocolError, RigWrench
from hardware.rig.netft_rdt import (
    RDT_PORT,
    RDT_RECORD_SIZE,
    STATUS_CONDITION_BIT,
    NetFtScaling,
    RdtCommand,
    RdtRecord,
    make_rdt_request,
    parse_netftapi2,
    parse_rdt_records,
    sequence_step,
)

__all__ = [
    "NetFtConfig",
    "NetFtSensor",
    "NetFtStats",
    "NetFtStatusError",
    "read_netft_scaling",
]


# How many of the latest missing sequence numbers are remembered: a record that arrives later
# is then counted as late (out of order) instead of lost.
_MISSING_REMEMBERED = 256


class NetFtStatusError(RigError):
    """The box reported a condition in a record's status word (``status``)."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True, slots=True)
class NetFtConfig:
    """Where the box is and how long to wait for it.

    Attributes:
        host: the box's IPv4 address (factory default 192.168.1.1).
        port: its RDT port.
        reply_timeout_s: how long a read waits for a new record, s.
        start_attempts: start requests sent before giving up (UDP may lose one).
        mount_yaw_rad: rotation of the sensor's x axis from the base frame's X about z, rad.
    """

    host: str
    port: int = RDT_PORT
    reply_timeout_s: float = 0.5
    start_attempts: int = 5
    mount_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.reply_timeout_s) and self.reply_timeout_s > 0):
            raise ValueError(f"reply_timeout_s must be positive, not {self.reply_timeout_s}")
        if self.start_attempts < 1:
            raise ValueError(f"start_attempts must be ≥ 1, not {self.start_attempts}")


@dataclass(frozen=True, slots=True)
class NetFtStats:
    """What the stream has delivered so far.

    Attributes:
        accepted: records taken in sequence order.
        lost: records the sequence numbers say have not arrived (one that arrives late, among
            the last 256 missing, moves from here to ``out_of_order``).
        out_of_order: records dropped because they were not ahead of the last accepted one
            (late ones and duplicates).
        malformed: datagrams that were not whole records.
        last_status: the status word of the last accepted record.
    """

    accepted: int
    lost: int
    out_of_order: int
    malformed: int
    last_status: int


def read_netft_scaling(host: str, *, http_port: int = 80, timeout_s: float = 2.0) -> NetFtScaling:
    """The box's active counts-per-force/torque and units, from its ``/netftapi2.xml``.

    Raises:
        RigProtocolError: the box does not answer, or answers something else.
    """
    url = f"http://{host}:{http_port}/netftapi2.xml"
    try:
        res = httpx.get(url, timeout=timeout_s)
        res.raise_for_status()
    except httpx.HTTPError as exc:
        raise RigProtocolError(
            f"the Net F/T configuration could not be read from {url}: {exc}"
        ) from exc
    try:
        return parse_netftapi2(res.text)
    except ValueError as exc:
        raise RigProtocolError(f"{url}: {exc}") from exc


class NetFtSensor(ForceTorqueSensor):
    """The F/T sensor through its Net F/T box (RDT real-time streaming).

    Args:
        scaling: counts to SI (:func:`read_netft_scaling`).
        config: where the box is.
        clock: the readings' time stamp source, s (monotonic).

    Raises:
        RigProtocolError: the box sent no record after ``config.start_attempts`` start requests.
    """

    def __init__(
        self,
        scaling: NetFtScaling,
        config: NetFtConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scaling = scaling
        self.config = config
        self._clock = clock
        self._n_per_count = scaling.newton_per_count
        self._nm_per_count = scaling.newton_metre_per_count
        self._last_seq: int | None = None
        self._missing: dict[int, bool] = {}  # recent gaps' sequence numbers, oldest first
        self._fresh: RdtRecord | None = None
        self._accepted = self._lost = self._out_of_order = self._malformed = 0
        self._last_status = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # connect(): the kernel delivers only the box's datagrams to this socket.
            self._sock.connect((config.host, config.port))
            self._start()
        except BaseException:
            self._sock.close()
            raise

    # -- the stream ---------------------------------------------------------------------

    def _send(self, command: RdtCommand) -> None:
        try:
            self._sock.send(make_rdt_request(command, 0))
        except OSError as exc:
            raise RigProtocolError(f"the Net F/T at {self._where()} is unreachable: {exc}") from exc

    def _where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _start(self) -> None:
        for _ in range(self.config.start_attempts):
            self._send(RdtCommand.START_REALTIME_STREAMING)
            if self._wait_for_fresh(self.config.reply_timeout_s) is not None:
                return
        raise RigProtocolError(
            f"no RDT data from the Net F/T at {self._where()} after "
            f"{self.config.start_attempts} start requests: check its address, that RDT is "
            "enabled on its web page, and that no other program is streaming from it"
        )

    def _take(self, data: bytes) -> None:
        """Account for one datagram; keep its newest in-sequence record as the fresh one."""
        try:
            records = parse_rdt_records(data)
        except ValueError:
            self._malformed += 1
            return
        for rec in records:
            if self._last_seq is not None:
                step = sequence_step(self._last_seq, rec.rdt_sequence)
                if step <= 0:
                    self._out_of_order += 1
                    if self._missing.pop(rec.rdt_sequence, False):
                        self._lost -= 1  # it was late, not lost
                    continue
                self._lost += step - 1
                for k in range(1, min(step, _MISSING_REMEMBERED + 1)):
                    self._missing[(self._last_seq + k) & 0xFFFF_FFFF] = True
                while len(self._missing) > _MISSING_REMEMBERED:
                    self._missing.pop(next(iter(self._missing)))
            self._last_seq = rec.rdt_sequence
            self._accepted += 1
            self._last_status = rec.status
            self._fresh = rec

    def _recv_ready(self, timeout_s: float) -> bool:
        """Take every datagram that is waiting (waiting up to ``timeout_s`` for the first)."""
        got = False
        wait = timeout_s
        while True:
            ready, _, _ = select.select([self._sock], [], [], wait)
            if not ready:
                return got
            try:
                data = self._sock.recv(RDT_RECORD_SIZE * 40 + 1)
            except OSError as exc:  # e.g. ICMP port unreachable on a connected socket
                raise RigProtocolError(f"the Net F/T at {self._where()}: {exc}") from exc
            self._take(data)
            got = True
            wait = 0.0

    def _wait_for_fresh(self, timeout_s: float) -> RdtRecord | None:
        """Take what is waiting; the newest unread record, waiting up to ``timeout_s`` for one."""
        deadline = time.monotonic() + timeout_s
        self._recv_ready(0.0)
        while self._fresh is None:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._recv_ready(left)
        return self._fresh

    # -- the sensor interface -----------------------------------------------------------

    @property
    def mount_yaw_rad(self) -> float:
        """The configured mounting yaw, rad."""
        return self.config.mount_yaw_rad

    @property
    def stats(self) -> NetFtStats:
        """Counts of accepted, lost, out-of-order and malformed records."""
        return NetFtStats(
            accepted=self._accepted,
            lost=self._lost,
            out_of_order=self._out_of_order,
            malformed=self._malformed,
            last_status=self._last_status,
        )

    def read(self) -> RigWrench:
        """The newest record since the previous read, in SI (sensor frame).

        Raises:
            RigProtocolError: no new record within ``config.reply_timeout_s``.
            NetFtStatusError: that record's status word reports a condition.
        """
        rec = self._wait_for_fresh(self.config.reply_timeout_s)
        if rec is None:
            raise RigProtocolError(
                f"no new RDT record from the Net F/T at {self._where()} within "
                f"{self.config.reply_timeout_s:g} s (is another program streaming from it?)"
            )
        self._fresh = None
        if rec.status & STATUS_CONDITION_BIT:
            raise NetFtStatusError(
                f"the Net F/T at {self._where()} reports status 0x{rec.status:08X} "
                "(see the status on its web page); this sample is not used",
                rec.status,
            )
        c = np.array(rec.counts, dtype=np.float64)
        force_n = c[:3] * self._n_per_count
        torque_nm = c[3:] * self._nm_per_count
        force_n.flags.writeable = False
        torque_nm.flags.writeable = False
        return RigWrench(time_s=self._clock(), force_n=force_n, torque_nm=torque_nm)

    def bias(self) -> None:
        """Ask the box to tare: it subtracts its current reading from later ones (software
        bias). The sensor must be unloaded."""
        self._send(RdtCommand.SET_SOFTWARE_BIAS)

    def close(self) -> None:
        """Stop the stream and release the socket."""
        try:
            self._send(RdtCommand.STOP_STREAMING)
        finally:
            self._sock.close()
