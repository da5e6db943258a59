"""The paper's ATI Gamma (FT06147) read through an NI DAQ card (layer: hardware, rig driver).

The paper's rig reads an ATI Gamma through a data-acquisition card: six differential gauge
voltages (±10 V), turned into force and torque with the transducer's calibration file
``FT06147.cal``. This is :class:`hardware.rig.ati_daq.AtiDaqSensor` with that wiring and file;
see :mod:`hardware.rig.ati_calibration` for the math and :mod:`hardware.rig.ati_daq` for the
card. A Gamma behind ATI's Net F/T box is read with :class:`hardware.rig.ati_netft.NetFtSensor`
instead. The simulated rig uses :class:`hardware.rig.sim.SimForceTorqueSensor`.

Needs the ``rig`` extra (``nidaqmx``) and NI's NI-DAQmx driver; without them the constructor
raises :class:`~hardware.rig.interfaces.HardwareDriverMissingError` saying what to install,
before it looks for the calibration file. Its reading test is marked ``hardware``.
"""

from __future__ import annotations

from dataclasses import dataclass

from hardware.rig.ati_calibration import load_ati_calibration
from hardware.rig.ati_daq import AtiDaqConfig, AtiDaqSensor, open_nidaqmx_task

__all__ = ["AtiGammaConfig", "AtiGammaDaq"]

# The card's input range for a Gamma's gauges (OutputRange 20, bipolar), V. The calibration's
# own limit is checked on every reading.
GAUGE_RANGE_V = 10.0


@dataclass(frozen=True, slots=True)
class AtiGammaConfig:
    """Where the sensor is wired and how it is mounted.

    Attributes:
        device: DAQ device and channels, e.g. ``"Dev1/ai0:5"`` (NI-DAQmx naming).
        calibration_file: ATI calibration file of this sensor (``FT06147.cal``).
        sample_rate_hz: DAQ sample rate, Hz.
        mount_yaw_rad: rotation of the sensor's x axis from the base frame's X, rad.
    """

    device: str = "Dev1/ai0:5"
    calibration_file: str = "FT06147.cal"
    sample_rate_hz: float = 1000.0
    mount_yaw_rad: float = 0.0


class AtiGammaDaq(AtiDaqSensor):
    """The paper's F/T sensor on its DAQ card (call :meth:`tare` unloaded before measuring).

    Raises:
        HardwareDriverMissingError: ``nidaqmx`` or NI's driver is missing (named in the message).
        FileNotFoundError: no calibration file at ``config.calibration_file``.
        CalibrationFileError: the file cannot be used (the message says why).
        RigError: the card refused the channels.
    """

    def __init__(self, config: AtiGammaConfig | None = None) -> None:
        self.gamma_config = config or AtiGammaConfig()
        daq = AtiDaqConfig(
            channels=self.gamma_config.device,
            sample_rate_hz=self.gamma_config.sample_rate_hz,
            mount_yaw_rad=self.gamma_config.mount_yaw_rad,
        )
        # The driver first: without it nothing else can be checked on this PC.
        task = open_nidaqmx_task(daq, max_voltage_v=GAUGE_RANGE_V)
        try:
            calibration = load_ati_calibration(self.gamma_config.calibration_file)
        except BaseException:
            task.close()
            raise
        super().__init__(calibration, config=daq, task=task)
