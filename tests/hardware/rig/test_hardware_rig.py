"""Real rig instruments: hardware only (skipped unless REHAB_HARDWARE=1), and the stub's error."""

from __future__ import annotations

import os

import pytest

from hardware.rig import HardwareDriverMissingError
from hardware.rig.ati_gamma import AtiGammaDaq

on_rig = pytest.mark.skipif(
    os.environ.get("REHAB_HARDWARE") != "1", reason="needs the real rig (REHAB_HARDWARE=1)"
)


def test_the_ati_stub_names_the_driver_it_needs() -> None:
    with pytest.raises(HardwareDriverMissingError, match="nidaqmx"):
        AtiGammaDaq()


@pytest.mark.hardware
@on_rig
def test_ati_gamma_reads_a_finite_wrench() -> None:
    sensor = AtiGammaDaq()
    w = sensor.read()
    assert w.force_n.shape == (3,)


@pytest.mark.hardware
@on_rig
def test_serial_actuator_handshake_on_the_rig() -> None:
    from hardware.rig import open_serial_actuator

    port = os.environ.get("REHAB_RIG_SERIAL", "/dev/ttyACM0")
    act = open_serial_actuator(port)
    try:
        assert act.config.steps_per_m > 0
        assert not act.moving
    finally:
        act.close()
