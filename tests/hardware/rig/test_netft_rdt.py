"""RDT bytes worked out by hand (ATI Net F/T: big-endian 8-byte requests, 36-byte records)."""

from __future__ import annotations

import pytest

from hardware.rig.netft_rdt import (
    NetFtScaling,
    RdtCommand,
    RdtRecord,
    make_rdt_record,
    make_rdt_request,
    parse_netftapi2,
    parse_rdt_records,
    parse_rdt_request,
    sequence_step,
)

RECORD = RdtRecord(1, 0x102, 0, (1_000_000, -2, 0, 0x7FFF_FFFF, -0x8000_0000, 5))
RECORD_BYTES = bytes.fromhex(
    "00000001 00000102 00000000 000f4240 fffffffe 00000000 7fffffff 80000000 00000005"
)


def test_requests() -> None:
    assert make_rdt_request(RdtCommand.START_REALTIME_STREAMING) == bytes.fromhex(
        "1234 0002 00000000"
    )
    assert make_rdt_request(RdtCommand.STOP_STREAMING) == bytes.fromhex("1234 0000 00000000")
    assert make_rdt_request(RdtCommand.SET_SOFTWARE_BIAS) == bytes.fromhex("1234 0042 00000000")
    assert make_rdt_request(RdtCommand.START_BUFFERED_STREAMING, 0x01020304) == bytes.fromhex(
        "1234 0003 01020304"
    )
    assert parse_rdt_request(bytes.fromhex("1234 0002 0000000a")) == (2, 10)
    with pytest.raises(ValueError, match="header 0x4321"):
        parse_rdt_request(bytes.fromhex("4321 0002 00000000"))
    with pytest.raises(ValueError, match="uint32"):
        make_rdt_request(RdtCommand.START_REALTIME_STREAMING, -1)


def test_records() -> None:
    assert make_rdt_record(RECORD) == RECORD_BYTES
    assert parse_rdt_records(RECORD_BYTES) == [RECORD]
    # the buffered modes pack several records into one datagram
    second = RdtRecord(2, 0x103, 0x8000_0001, (0, 0, 0, 0, 0, -1))
    assert parse_rdt_records(RECORD_BYTES + make_rdt_record(second)) == [RECORD, second]
    with pytest.raises(ValueError, match="multiple of 36"):
        parse_rdt_records(RECORD_BYTES[:35])


def test_sequence_steps_across_the_wrap() -> None:
    assert sequence_step(7, 8) == 1
    assert sequence_step(7, 11) == 4  # three lost
    assert sequence_step(8, 7) == -1  # late
    assert sequence_step(8, 8) == 0  # duplicate
    assert sequence_step(0xFFFF_FFFF, 0) == 1
    assert sequence_step(0, 0xFFFF_FFFF) == -1


def test_scaling_from_the_box_configuration() -> None:
    xml = (
        "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>1000</cfgcpt>"
        "<scfgfu>lbf</scfgfu><scfgtu>N-mm</scfgtu></netft>"
    )
    s = parse_netftapi2(xml)
    assert s == NetFtScaling(1_000_000, 1000, "lbf", "N-mm")
    assert s.newton_per_count == pytest.approx(4.4482216152605e-6, rel=1e-12)
    assert s.newton_metre_per_count == pytest.approx(1e-6, rel=1e-12)
    with pytest.raises(ValueError, match="no <cfgcpt>"):
        parse_netftapi2("<netft><cfgcpf>1</cfgcpf></netft>")
    with pytest.raises(ValueError, match="not positive"):
        parse_netftapi2(xml.replace("1000000", "0"))
    with pytest.raises(ValueError, match="unknown torque unit"):
        NetFtScaling(1, 1, "N", "furlong-stone")
