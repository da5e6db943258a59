"""The DAQ wrapping of the F/T sensor with an injected voltage task (nidaqmx needs NI's driver);
the calibration math itself is tested on real files in test_ati_calibration.py."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import pytest

from hardware.rig import HardwareDriverMissingError, RigError
from hardware.rig.ati_calibration import SensorSaturatedError, load_ati_calibration
from hardware.rig.ati_daq import AtiDaqConfig, AtiDaqSensor

CAL = load_ati_calibration(Path(__file__).parent / "ati_files" / "FT99002.cal")
# FT99002: F = (2·G0, 3·G1, 10·G2) N; T = (2·G3 + 0.02·Fy, 4·G4 − 0.02·Fx, 5·G5) N·m


class ScriptedTask:
    """A voltage task that answers the given blocks (channel-major, as nidaqmx does)."""

    def __init__(self, blocks: list[Any]) -> None:
        self.blocks = list(blocks)
        self.reads: list[tuple[int, float]] = []
        self.closed = False

    def read(self, number_of_samples_per_channel: int, timeout: float) -> Any:
        self.reads.append((number_of_samples_per_channel, timeout))
        return self.blocks.pop(0)

    def close(self) -> None:
        self.closed = True


def block(*samples: list[float]) -> list[list[float]]:
    """Samples (one list of 6 gauge voltages each) as channel-major lists."""
    return [list(ch) for ch in zip(*samples, strict=True)]


def test_a_reading_is_the_calibrated_mean_of_one_block() -> None:
    task = ScriptedTask(
        [block([0.9, 2.1, 0.4, 0.1, 0.1, 0.3], [1.1, 1.9, 0.6, 0.1, 0.3, 0.3])]
    )  # mean (1, 2, 0.5, 0.1, 0.2, 0.3)
    config = AtiDaqConfig(samples_per_reading=2, read_timeout_s=0.5)
    sensor = AtiDaqSensor(CAL, config=config, task=task, clock=lambda: 12.5)
    w = sensor.read()
    assert task.reads == [(2, 0.5)]
    assert w.time_s == 12.5
    assert w.force_n.tolist() == pytest.approx([2.0, 6.0, 5.0], rel=1e-12)
    assert w.torque_nm.tolist() == pytest.approx([0.32, 0.76, 1.5], rel=1e-12)
    sensor.close()
    assert task.closed


def test_the_tare_is_subtracted_from_later_readings() -> None:
    unloaded = [0.5, -0.5, 0.25, 0.0, 0.0, 0.1]
    loaded = [1.5, 1.5, 0.75, 0.1, 0.2, 0.4]  # unloaded + (1, 2, 0.5, 0.1, 0.2, 0.3)
    task = ScriptedTask([block(unloaded), block(unloaded), block(loaded)])
    sensor = AtiDaqSensor(CAL, config=AtiDaqConfig(samples_per_reading=1), task=task)
    assert sensor.tare(blocks=2).tolist() == pytest.approx(unloaded)
    w = sensor.read()
    assert w.force_n.tolist() == pytest.approx([2.0, 6.0, 5.0], rel=1e-12)
    assert w.torque_nm.tolist() == pytest.approx([0.32, 0.76, 1.5], rel=1e-12)


def test_one_sample_per_channel_in_nidaqmx_flat_shape() -> None:
    # nidaqmx answers a 1-sample read of several channels with one value per channel
    task = ScriptedTask([[1.0, 2.0, 0.5, 0.1, 0.2, 0.3]])
    sensor = AtiDaqSensor(CAL, config=AtiDaqConfig(samples_per_reading=1), task=task)
    assert sensor.read().force_n.tolist() == pytest.approx([2.0, 6.0, 5.0], rel=1e-12)


def test_one_saturated_sample_is_not_averaged_away() -> None:
    task = ScriptedTask([block([0.0, 0.0, 5.0, 0, 0, 0], [0.0, 0.0, -4.0, 0, 0, 0])])
    sensor = AtiDaqSensor(CAL, config=AtiDaqConfig(samples_per_reading=2), task=task)
    with pytest.raises(SensorSaturatedError, match=r"G2 at 5\.000 V"):
        sensor.read()


def test_samples_of_another_shape_are_a_rig_error() -> None:
    task = ScriptedTask([[[0.0] * 2] * 5])  # five channels, not six
    sensor = AtiDaqSensor(CAL, config=AtiDaqConfig(samples_per_reading=2), task=task)
    with pytest.raises(RigError, match=r"shape \(5, 2\); expected 6 channels × 2"):
        sensor.read()


def test_the_planar_force_is_turned_into_the_base_frame() -> None:
    task = ScriptedTask([[1.0, 2.0, 0.5, 0.1, 0.2, 0.3]])  # F = (2, 6, 5) N
    config = AtiDaqConfig(samples_per_reading=1, mount_yaw_rad=math.pi / 2)
    sensor = AtiDaqSensor(CAL, config=config, task=task)
    fx, fy = sensor.planar_force_on_sensor_base_n()
    assert (fx, fy) == pytest.approx((-6.0, 2.0), abs=1e-12)


def test_without_the_extra_the_error_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # as if the package were not installed
    with pytest.raises(HardwareDriverMissingError, match=r"pip install .*\.\[rig\]"):
        AtiDaqSensor(CAL)


def test_bad_configurations_are_refused() -> None:
    with pytest.raises(ValueError, match="samples_per_reading"):
        AtiDaqConfig(samples_per_reading=0)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        AtiDaqConfig(sample_rate_hz=math.inf)
