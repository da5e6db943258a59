"""A Net F/T box's network side, for tests and dry runs: RDT over UDP and ``/netftapi2.xml``
over HTTP, both on 127.0.0.1 (layer: hardware, rig; emulator, not used on the rig).

Unicast only, loopback only. It answers what the real box answers, from the same bytes
(:mod:`hardware.rig.netft_rdt`): a start request registers its sender as the stream's client
(one client, as on the box), a stop request ends the stream, a software-bias request makes
the current load the new zero. What it sends is up to its user, so that tests decide exactly
which datagrams arrive: :meth:`NetFtEmulator.emit` sends the next records of the stream at the
load set with :meth:`NetFtEmulator.set_load`; :meth:`NetFtEmulator.skip` advances the sequence
without sending (lost datagrams); :meth:`NetFtEmulator.send_record` and
:meth:`NetFtEmulator.send_raw` send anything at all (out of order, duplicated, malformed). The
box's answer to a start request, one record at once, is what a real box's stream begins with;
``ignore_starts`` drops start requests as a lossy network would. For dry runs,
:meth:`NetFtEmulator.stream` emits records at a steady period, as a real box streams.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from hardware.rig.netft_rdt import (
    NetFtScaling,
    RdtCommand,
    RdtRecord,
    make_rdt_record,
    parse_rdt_request,
)

__all__ = ["NetFtEmulator"]

_log = logging.getLogger(__name__)
LOOPBACK = "127.0.0.1"


def _int32(value: float) -> int:
    n = round(value)
    if not -(2**31) <= n < 2**31:
        raise ValueError(f"{value} counts do not fit in an RDT record's int32")
    return n


class NetFtEmulator:
    """The emulated box. Use as a context manager, or call :meth:`close`.

    Args:
        scaling: the configuration it serves and scales loads with.
        rdt_port: its UDP port (0: any free one; see :attr:`rdt_address`).
        http: also serve ``/netftapi2.xml`` (see :attr:`http_port`).
        last_sequence: the stream's sequence counters before its first record (uint32).
    """

    def __init__(
        self,
        scaling: NetFtScaling | None = None,
        *,
        rdt_port: int = 0,
        http: bool = True,
        last_sequence: int = 0,
    ) -> None:
        self.scaling = scaling or NetFtScaling(1_000_000, 1_000_000, "N", "Nm")
        self.requests: list[tuple[int, int]] = []  # (command, sample_count) as received
        self.ignore_starts = 0
        self._lock = threading.Lock()
        self._client: tuple[str, int] | None = None
        self._rdt_sequence = last_sequence & 0xFFFF_FFFF
        self._ft_sequence = last_sequence & 0xFFFF_FFFF
        self._load_counts = (0, 0, 0, 0, 0, 0)
        self._bias_counts = (0, 0, 0, 0, 0, 0)
        self._status = 0
        self._stop = threading.Event()
        self._streamer: tuple[threading.Event, threading.Thread] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((LOOPBACK, rdt_port))
        self._sock.settimeout(0.05)  # how often the thread looks at the stop flag
        self._thread = threading.Thread(target=self._serve, name="netft-emulator", daemon=True)
        self._thread.start()
        self._http: ThreadingHTTPServer | None = None
        if http:
            self._http = ThreadingHTTPServer((LOOPBACK, 0), self._http_handler())
            threading.Thread(target=self._http.serve_forever, daemon=True).start()

    # -- addresses ------------------------------------------------------------------------

    @property
    def rdt_address(self) -> tuple[str, int]:
        """(host, port) of its RDT socket."""
        host, port = self._sock.getsockname()
        return str(host), int(port)

    @property
    def http_port(self) -> int:
        """Its HTTP port (the real box uses 80)."""
        if self._http is None:
            raise RuntimeError("this emulator serves no HTTP")
        return int(self._http.server_address[1])

    @property
    def streaming(self) -> bool:
        """Whether a client has started a stream (and not stopped it)."""
        with self._lock:
            return self._client is not None

    def netftapi2_xml(self) -> str:
        """The configuration document it serves."""
        s = self.scaling
        return (
            '<?xml version="1.0" encoding="utf-8"?>\n<netft>'
            f"<cfgcpf>{s.counts_per_force:g}</cfgcpf><cfgcpt>{s.counts_per_torque:g}</cfgcpt>"
            f"<scfgfu>{s.force_unit}</scfgfu><scfgtu>{s.torque_unit}</scfgtu>"
            "<comrdtrate>1000</comrdtrate></netft>\n"
        )

    # -- what it measures ---------------------------------------------------------------

    def set_load(
        self,
        force_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
        torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """The load on the emulated sensor (before the box's bias), SI."""
        f, t = self.scaling.newton_per_count, self.scaling.newton_metre_per_count
        c = [_int32(v / f) for v in force_n] + [_int32(v / t) for v in torque_nm]
        with self._lock:
            self._load_counts = (c[0], c[1], c[2], c[3], c[4], c[5])

    def set_status(self, status: int) -> None:
        """The status word of the following records."""
        with self._lock:
            self._status = status

    # -- what it sends ------------------------------------------------------------------

    def _next_record(self) -> RdtRecord:
        """Under the lock: the stream's next record."""
        self._rdt_sequence = (self._rdt_sequence + 1) & 0xFFFF_FFFF
        self._ft_sequence = (self._ft_sequence + 1) & 0xFFFF_FFFF
        counts = tuple(a - b for a, b in zip(self._load_counts, self._bias_counts, strict=True))
        return RdtRecord(
            self._rdt_sequence,
            self._ft_sequence,
            self._status,
            (counts[0], counts[1], counts[2], counts[3], counts[4], counts[5]),
        )

    def next_record(self) -> RdtRecord:
        """The stream's next record, not sent (send it later with :meth:`send_record`)."""
        with self._lock:
            return self._next_record()

    def emit(self, n: int = 1) -> list[RdtRecord]:
        """Send the stream's next ``n`` records to the client; returns them.

        Raises:
            RuntimeError: no client has started a stream.
        """
        with self._lock:
            records = [self._next_record() for _ in range(n)]
        for rec in records:
            self.send_record(rec)
        return records

    def skip(self, n: int) -> None:
        """Advance the stream by ``n`` records without sending them (lost on the way)."""
        with self._lock:
            for _ in range(n):
                self._next_record()

    def send_record(self, record: RdtRecord) -> None:
        """Send one record as it is (any sequence number)."""
        self.send_raw(make_rdt_record(record))

    def send_raw(self, data: bytes) -> None:
        """Send one datagram to the client.

        Raises:
            RuntimeError: no client has started a stream.
        """
        with self._lock:
            client = self._client
        if client is None:
            raise RuntimeError("no client has started a stream")
        self._sock.sendto(data, client)

    def stream(self, period_s: float) -> None:
        """Emit a record every ``period_s`` while a client streams (as the box does), until
        :meth:`stop_streaming` or :meth:`close`: for dry runs. Deadline-scheduled."""
        if not period_s > 0:
            raise ValueError(f"period_s must be positive, not {period_s}")
        self.stop_streaming()
        stop = threading.Event()

        def run() -> None:
            next_due = time.monotonic()
            while not stop.is_set():
                if self.streaming:
                    with contextlib.suppress(RuntimeError):  # the client stopped meanwhile
                        self.emit(1)
                next_due += period_s
                now = time.monotonic()
                if next_due < now:  # fell behind: skip forward, do not burst
                    next_due = now
                stop.wait(next_due - now)

        self._streamer = (stop, threading.Thread(target=run, name="netft-stream", daemon=True))
        self._streamer[1].start()

    def stop_streaming(self) -> None:
        """End :meth:`stream` (the client's stream stays started)."""
        if self._streamer is not None:
            stop, thread = self._streamer
            stop.set()
            thread.join(timeout=5)
            self._streamer = None

    # -- the box's side of the protocol -----------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, sender = self._sock.recvfrom(64)
            except TimeoutError:
                continue
            except OSError:
                return  # closed
            try:
                command, count = parse_rdt_request(data)
            except ValueError as exc:
                _log.warning("ignored a request from %s: %s", sender, exc)
                continue
            self.requests.append((command, count))
            self._handle(command, (str(sender[0]), int(sender[1])))

    def _handle(self, command: int, sender: tuple[str, int]) -> None:
        if command == RdtCommand.START_REALTIME_STREAMING:
            with self._lock:
                if self.ignore_starts > 0:
                    self.ignore_starts -= 1
                    return
                self._client = sender
            self.emit(1)
        elif command == RdtCommand.STOP_STREAMING:
            with self._lock:
                self._client = None
        elif command == RdtCommand.SET_SOFTWARE_BIAS:
            with self._lock:
                self._bias_counts = self._load_counts

    def _http_handler(self) -> type[BaseHTTPRequestHandler]:
        emulator = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path != "/netftapi2.xml":
                    self.send_error(404)
                    return
                body = emulator.netftapi2_xml().encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:  # the stdlib names it format
                _log.debug(format, *args)

        return Handler

    # -- life ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop serving and release the sockets."""
        self.stop_streaming()
        self._stop.set()
        self._thread.join(timeout=5)
        self._sock.close()
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()

    def __enter__(self) -> NetFtEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
