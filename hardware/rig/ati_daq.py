"""An ATI F/T transducer read through an NI DAQ card with ``nidaqmx`` (layer: hardware, rig
driver).

The transducer's six strain-gauge signals go to six differential analog inputs of the card
(``Dev1/ai0:5``); :mod:`hardware.rig.ati_calibration` turns their voltages into force and
torque with the transducer's calibration file. This module is only the wrapping: a
:class:`VoltageTask` (what an ``nidaqmx.Task`` with one voltage channel per gauge offers) read
in blocks, each block averaged into one reading, and the tare (bias voltages) taken with the
sensor unloaded.

``nidaqmx`` is an optional extra (``pip install -c constraints.txt -e ".[rig]"``) and needs
NI's NI-DAQmx driver at run time; it is imported only when :func:`open_nidaqmx_task` is
called, and its absence (or the driver's) is a
:class:`~hardware.rig.interfaces.HardwareDriverMissingError` that says what to install.
Tests inject a task instead.
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hardware.rig.ati_calibration import (
    AtiCalibration,
    check_not_saturated,
    mean_bias_v,
    voltages_to_wrench,
)
from hardware.rig.interfaces import (
    ForceTorqueSensor,
    HardwareDriverMissingError,
    RigError,
    RigWrench,
)

FloatArray = NDArray[np.float64]

__all__ = ["AtiDaqConfig", "AtiDaqSensor", "VoltageTask", "open_nidaqmx_task"]

RIG_EXTRA_HINT = 'pip install -c constraints.txt -e ".[rig]"'


class VoltageTask(Protocol):
    """A started, continuous voltage acquisition with one channel per gauge.

    ``read(n)`` returns the next ``n`` samples of every channel, V: a list per channel
    (``nidaqmx``'s shape for several channels), or, for ``n == 1``, one value per channel.
    """

    def read(self, number_of_samples_per_channel: int, timeout: float) -> Any:
        """The next samples (see the class docstring)."""
        ...

    def close(self) -> None:
        """Stop the acquisition and release the card."""
        ...


@dataclass(frozen=True, slots=True)
class AtiDaqConfig:
    """Where the transducer is wired, how it is read and how it is mounted.

    Attributes:
        channels: the card's physical channels, one per gauge in the calibration's order
            (NI-DAQmx naming, e.g. ``"Dev1/ai0:5"``).
        sample_rate_hz: the card's sample clock, Hz.
        samples_per_reading: samples per channel averaged into one reading (≥ 1).
        read_timeout_s: how long a read may wait for its samples, s.
        mount_yaw_rad: rotation of the sensor's x axis from the base frame's X about z, rad.
    """

    channels: str = "Dev1/ai0:5"
    sample_rate_hz: float = 1000.0
    samples_per_reading: int = 10
    read_timeout_s: float = 1.0
    mount_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise ValueError(f"sample_rate_hz must be positive, not {self.sample_rate_hz}")
        if self.samples_per_reading < 1:
            raise ValueError(f"samples_per_reading must be ≥ 1, not {self.samples_per_reading}")
        if not (math.isfinite(self.read_timeout_s) and self.read_timeout_s > 0):
            raise ValueError(f"read_timeout_s must be positive, not {self.read_timeout_s}")


def _import_nidaqmx() -> Any:
    try:
        return importlib.import_module("nidaqmx")  # untyped; an optional extra
    except ImportError as exc:
        raise HardwareDriverMissingError(
            "reading the F/T sensor through an NI DAQ card needs the 'nidaqmx' package: "
            f"{RIG_EXTRA_HINT} (and NI's NI-DAQmx driver on this PC)"
        ) from exc


class _NidaqmxTask:
    """An ``nidaqmx.Task`` whose errors become :class:`~hardware.rig.interfaces.RigError`."""

    def __init__(self, task: Any, errors: Any) -> None:
        self._task = task
        self._errors = errors

    def read(self, number_of_samples_per_channel: int, timeout: float) -> Any:
        try:
            return self._task.read(
                number_of_samples_per_channel=number_of_samples_per_channel, timeout=timeout
            )
        except self._errors.Error as exc:
            raise RigError(f"reading the F/T channels failed: {exc}") from exc

    def close(self) -> None:
        try:
            self._task.close()
        except self._errors.Error as exc:
            raise RigError(f"closing the DAQ task failed: {exc}") from exc


def open_nidaqmx_task(config: AtiDaqConfig, *, max_voltage_v: float) -> VoltageTask:
    """A started continuous ``nidaqmx`` task on ``config.channels``: differential inputs,
    range ±``max_voltage_v`` (the calibration's gauge limit), sampled at ``config.sample_rate_hz``.

    Raises:
        HardwareDriverMissingError: ``nidaqmx`` or the NI-DAQmx driver is not installed.
        RigError: the card refused the configuration (its message is kept).
    """
    nidaqmx = _import_nidaqmx()
    constants = importlib.import_module("nidaqmx.constants")
    errors = importlib.import_module("nidaqmx.errors")
    try:
        task = nidaqmx.Task()
    except errors.DaqNotFoundError as exc:
        raise HardwareDriverMissingError(
            "the 'nidaqmx' package is installed but NI's NI-DAQmx driver is not: install it "
            "from NI (nidaqmx's documentation: python -m nidaqmx installdriver)"
        ) from exc
    except errors.Error as exc:
        raise RigError(f"the DAQ card could not be opened: {exc}") from exc
    try:
        task.ai_channels.add_ai_voltage_chan(
            config.channels,
            terminal_config=constants.TerminalConfiguration.DIFF,
            min_val=-max_voltage_v,
            max_val=max_voltage_v,
        )
        task.timing.cfg_samp_clk_timing(
            config.sample_rate_hz,
            sample_mode=constants.AcquisitionType.CONTINUOUS,
            samps_per_chan=max(1000, 10 * config.samples_per_reading),
        )
        task.start()
    except errors.Error as exc:
        task.close()
        raise RigError(f"the DAQ card refused the F/T channels {config.channels!r}: {exc}") from exc
    return _NidaqmxTask(task, errors)


class AtiDaqSensor(ForceTorqueSensor):
    """The F/T sensor through a DAQ card: each :meth:`read` averages one block of samples.

    Args:
        calibration: the transducer's calibration (from its ``.cal`` file).
        config: wiring and timing.
        task: the acquisition; none: :func:`open_nidaqmx_task` opens one on ``config.channels``.
        clock: the reading's time stamp source, s (monotonic).

    Raises:
        HardwareDriverMissingError: no ``task`` given and ``nidaqmx`` or its driver is missing.
    """

    def __init__(
        self,
        calibration: AtiCalibration,
        *,
        config: AtiDaqConfig | None = None,
        task: VoltageTask | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.calibration = calibration
        self.config = config or AtiDaqConfig()
        self._clock = clock
        self._bias_v: FloatArray | None = None
        self._task = (
            task
            if task is not None
            else open_nidaqmx_task(self.config, max_voltage_v=calibration.max_voltage_v)
        )

    @property
    def mount_yaw_rad(self) -> float:
        """The configured mounting yaw, rad."""
        return self.config.mount_yaw_rad

    @property
    def bias_v(self) -> FloatArray | None:
        """The tare's gauge voltages, V (none before :meth:`tare`)."""
        return self._bias_v

    def _block_v(self) -> FloatArray:
        """The next block of samples, shape (n_samples, n_gauges), V."""
        n = self.config.samples_per_reading
        raw = self._task.read(number_of_samples_per_channel=n, timeout=self.config.read_timeout_s)
        arr = np.asarray(raw, dtype=np.float64)
        g = self.calibration.n_gauges
        if arr.shape == (g,) and n == 1:
            arr = arr.reshape(g, 1)
        if arr.shape != (g, n):
            raise RigError(
                f"the DAQ returned samples of shape {arr.shape}; expected {g} channels × {n}"
            )
        return arr.T

    def tare(self, *, blocks: int = 10) -> FloatArray:
        """Take the bias with the sensor unloaded: the mean of ``blocks`` blocks, V; later
        readings subtract it. Returns the bias voltages, shape (n_gauges,)."""
        if blocks < 1:
            raise ValueError(f"blocks must be ≥ 1, not {blocks}")
        samples = np.vstack([self._block_v() for _ in range(blocks)])
        self._bias_v = mean_bias_v(samples, n_gauges=self.calibration.n_gauges)
        return self._bias_v

    def read(self) -> RigWrench:
        """One reading: the mean of one block, calibrated, minus the tare (sensor frame).

        Raises:
            RigError: the card failed or answered samples of another shape.
            SensorSaturatedError: a gauge reached its voltage limit within the block.
        """
        block = self._block_v()
        t = self._clock()
        # A saturated sample inside the block must not be hidden by the mean.
        check_not_saturated(self.calibration, block)
        force_n, torque_nm = voltages_to_wrench(
            self.calibration, block.mean(axis=0), bias_v=self._bias_v
        )
        return RigWrench(time_s=t, force_n=force_n, torque_nm=torque_nm)

    def close(self) -> None:
        """Stop the acquisition and release the card."""
        self._task.close()
