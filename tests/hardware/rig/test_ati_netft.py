"""The Net F/T driver against the emulated box on 127.0.0.1: real UDP datagrams, with the
losses, reorderings, duplicates, bad datagrams and status words a network and a box produce."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import pytest

from hardware.rig import RigProtocolError
from hardware.rig.ati_netft import (
    NetFtConfig,
    NetFtSensor,
    NetFtStatusError,
    read_netft_scaling,
)
from hardware.rig.netft_emulator import NetFtEmulator
from hardware.rig.netft_rdt import NetFtScaling, RdtCommand

LBF_N = 4.4482216152605
# 1000 counts per lbf and per N·mm: 1 count is LBF_N / 1000 N, or 1e-6 N·m
SCALING = NetFtScaling(1000, 1000, "lbf", "N-mm")
START = (int(RdtCommand.START_REALTIME_STREAMING), 0)


def wait_for(condition: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


@pytest.fixture
def box() -> Iterator[NetFtEmulator]:
    with NetFtEmulator(SCALING) as emulator:
        yield emulator


def connect(box: NetFtEmulator, **options: float) -> NetFtSensor:
    host, port = box.rdt_address
    config = NetFtConfig(host=host, port=port, reply_timeout_s=options.get("timeout_s", 5.0))
    return NetFtSensor(SCALING, config, clock=lambda: 42.0)


def test_start_then_readings_in_si_from_the_box_scaling(box: NetFtEmulator) -> None:
    assert read_netft_scaling("127.0.0.1", http_port=box.http_port) == SCALING
    box.set_load(force_n=(2 * LBF_N, -0.5 * LBF_N, 10 * LBF_N), torque_nm=(0.25, -0.001, 0.0))
    sensor = connect(box)
    assert box.requests == [START]
    w = sensor.read()  # the record the box answered the start with
    assert w.time_s == 42.0
    assert w.force_n.tolist() == pytest.approx([2 * LBF_N, -0.5 * LBF_N, 10 * LBF_N], rel=1e-12)
    assert w.torque_nm.tolist() == pytest.approx([0.25, -0.001, 0.0], rel=1e-12)
    assert sensor.stats.accepted == 1
    sensor.close()
    wait_for(lambda: not box.streaming, "the stop request")
    assert box.requests == [START, (int(RdtCommand.STOP_STREAMING), 0)]


def test_lost_datagrams_are_counted_and_the_newest_is_read(box: NetFtEmulator) -> None:
    sensor = connect(box)
    sensor.read()
    box.skip(3)  # three records lost on the way
    box.set_load(force_n=(1 * LBF_N, 0.0, 0.0))
    box.emit(1)
    assert sensor.read().force_n[0] == pytest.approx(LBF_N, rel=1e-12)
    assert (sensor.stats.accepted, sensor.stats.lost) == (2, 3)
    sensor.close()


def test_late_and_duplicate_records_are_dropped(box: NetFtEmulator) -> None:
    sensor = connect(box)
    sensor.read()
    box.set_load(force_n=(1 * LBF_N, 0.0, 0.0))
    older = box.next_record()
    box.set_load(force_n=(2 * LBF_N, 0.0, 0.0))
    newer = box.next_record()
    box.send_record(newer)
    box.send_record(older)  # arrives after a newer one: never returned
    assert sensor.read().force_n[0] == pytest.approx(2 * LBF_N, rel=1e-12)
    box.send_record(newer)  # a duplicate
    box.set_load(force_n=(3 * LBF_N, 0.0, 0.0))
    box.emit(1)
    assert sensor.read().force_n[0] == pytest.approx(3 * LBF_N, rel=1e-12)
    assert (sensor.stats.out_of_order, sensor.stats.lost, sensor.stats.accepted) == (2, 0, 3)
    sensor.close()


def test_a_record_with_the_status_bit_is_refused(box: NetFtEmulator) -> None:
    sensor = connect(box)
    sensor.read()
    box.set_status(0x8000_0100)
    box.emit(1)
    with pytest.raises(NetFtStatusError, match="status 0x80000100") as err:
        sensor.read()
    assert err.value.status == 0x8000_0100
    assert sensor.stats.last_status == 0x8000_0100
    box.set_status(0)
    box.set_load(force_n=(0.0, 0.0, 1 * LBF_N))
    box.emit(1)
    assert sensor.read().force_n[2] == pytest.approx(LBF_N, rel=1e-12)
    sensor.close()


def test_bad_datagrams_are_counted_and_ignored(box: NetFtEmulator) -> None:
    sensor = connect(box)
    sensor.read()
    box.send_raw(bytes(35))
    box.send_raw(b"\x12\x34")
    box.emit(1)
    sensor.read()
    assert (sensor.stats.malformed, sensor.stats.accepted) == (2, 2)
    sensor.close()


def test_the_sequence_wraps_without_a_loss() -> None:
    with NetFtEmulator(SCALING, last_sequence=0xFFFF_FFFD) as box:
        sensor = connect(box)
        for expected_sequence in (0xFFFF_FFFE, 0xFFFF_FFFF, 0, 1):
            if expected_sequence != 0xFFFF_FFFE:  # the first one answered the start
                assert box.emit(1)[0].rdt_sequence == expected_sequence
            sensor.read()
        assert (sensor.stats.accepted, sensor.stats.lost, sensor.stats.out_of_order) == (4, 0, 0)
        sensor.close()


def test_a_lost_start_request_is_sent_again(box: NetFtEmulator) -> None:
    box.ignore_starts = 1
    host, port = box.rdt_address
    sensor = NetFtSensor(SCALING, NetFtConfig(host=host, port=port, reply_timeout_s=1.0))
    # the first was dropped; the second answered (a slow machine may have sent a third)
    assert box.requests[:2] == [START, START]
    assert set(box.requests) == {START}
    sensor.read()
    sensor.close()


def test_a_box_that_never_answers_is_named(box: NetFtEmulator) -> None:
    box.ignore_starts = 99
    host, port = box.rdt_address
    config = NetFtConfig(host=host, port=port, reply_timeout_s=0.1, start_attempts=2)
    with pytest.raises(RigProtocolError, match=rf"no RDT data from the Net F/T at {host}:{port}"):
        NetFtSensor(SCALING, config)
    wait_for(lambda: len(box.requests) == 2, "the second start request")
    assert box.requests == [START, START]


def test_no_new_record_is_an_error_not_a_stale_reading(box: NetFtEmulator) -> None:
    sensor = connect(box, timeout_s=0.1)
    sensor.read()
    with pytest.raises(RigProtocolError, match="no new RDT record"):
        sensor.read()
    sensor.close()


def test_software_bias_makes_the_current_load_zero(box: NetFtEmulator) -> None:
    box.set_load(force_n=(3 * LBF_N, 0.0, 0.0), torque_nm=(0.0, 0.002, 0.0))
    sensor = connect(box)
    assert sensor.read().force_n[0] == pytest.approx(3 * LBF_N, rel=1e-12)
    sensor.bias()
    wait_for(lambda: (int(RdtCommand.SET_SOFTWARE_BIAS), 0) in box.requests, "the bias request")
    box.emit(1)
    w = sensor.read()
    assert w.force_n.tolist() == [0.0, 0.0, 0.0]
    assert w.torque_nm.tolist() == [0.0, 0.0, 0.0]
    sensor.close()


def test_an_unreachable_configuration_page_is_named() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RigProtocolError, match="configuration could not be read"):
        read_netft_scaling("127.0.0.1", http_port=port, timeout_s=2.0)


def test_a_streaming_box_is_read_at_the_readers_pace(box: NetFtEmulator) -> None:
    box.set_load(force_n=(0.0, 1 * LBF_N, 0.0))
    sensor = connect(box)
    box.stream(0.002)
    for _ in range(5):
        assert sensor.read().force_n[1] == pytest.approx(LBF_N, rel=1e-12)
    box.stop_streaming()
    assert sensor.stats.accepted >= 5
    assert (sensor.stats.out_of_order, sensor.stats.malformed) == (0, 0)
    sensor.close()
