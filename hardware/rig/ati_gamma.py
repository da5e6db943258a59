"""ATI Gamma six-axis F/T sensor through its DAQ: HARDWARE ONLY, a documented stub
(layer: hardware, rig driver).

The paper's rig reads an ATI Gamma (FT06147) through a data-acquisition card. A real reading
needs three things this project does not ship:

1. the DAQ driver: for an NI card, the NI-DAQmx runtime and the ``nidaqmx`` Python package
   (``pip install nidaqmx``), reading the six strain-gauge voltages (differential, ±10 V) at
   ≥ 1 kHz; for ATI's own Net F/T box instead, its UDP (RDT) interface;
2. the sensor's calibration file (``FT06147.cal``, from ATI, for this serial number): the 6×6
   matrix that turns the six voltages (minus the unloaded bias) into (Fx, Fy, Fz, Tx, Ty, Tz);
3. a tare: the bias voltages averaged with the sensor unloaded.

Until then :class:`AtiGammaDaq` raises :class:`~hardware.rig.interfaces.HardwareDriverMissingError`
naming what is missing. Its tests are marked ``hardware`` and skipped unless ``REHAB_HARDWARE=1``.
The simulated rig uses :class:`hardware.rig.sim.SimForceTorqueSensor` instead.
"""

from __future__ import annotations

from dataclasses import dataclass

from hardware.rig.interfaces import ForceTorqueSensor, HardwareDriverMissingError, RigWrench

__all__ = ["AtiGammaConfig", "AtiGammaDaq"]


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


class AtiGammaDaq(ForceTorqueSensor):
    """The real sensor (hardware only; not implemented: see the module docstring).

    Raises:
        HardwareDriverMissingError: always, naming the driver and files needed.
    """

    def __init__(self, config: AtiGammaConfig | None = None) -> None:
        self.config = config or AtiGammaConfig()
        raise HardwareDriverMissingError(
            "the ATI Gamma F/T sensor is read through its DAQ, which needs the NI-DAQmx runtime "
            "and the 'nidaqmx' Python package (or ATI's Net F/T UDP interface) plus the "
            f"sensor's calibration file {self.config.calibration_file!r}; neither is part of "
            "this project (hardware/rig/ati_gamma.py says what to implement)"
        )

    @property
    def mount_yaw_rad(self) -> float:
        """The configured mounting yaw, rad."""
        return self.config.mount_yaw_rad

    def read(self) -> RigWrench:  # pragma: no cover - the constructor already refused
        """Not implemented (hardware only)."""
        raise HardwareDriverMissingError("AtiGammaDaq.read is not implemented")
