"""Simulated-rig presets for the validation experiment (layer: backend validation, data).

``ideal`` — rigid transmission, no backlash, no friction, a noiseless F/T sensor, a very
stiff pin (2·10⁶ N/m, so the pin's own compliance costs < 0.2 % of the slope at 3000 N/m) and
no motor heating (the twins' thermal model would trip the 70 °C over-temperature fault after a
few high-stiffness tests, see the runner's cool-down): what the mapper's exact-kinematics force
profile should be reproduced against, through the firmware's quantised PD law.

``nonideal`` — what the paper blames for its results (Section V): gear backlash, the
structure's flexibility and friction, plus sensor noise. Parameters (estimates chosen to be of
the order the paper's figures suggest, not identified on our arm):

- backlash 0.004 rad total per gear (≈ 0.23°, a planetary gearbox of this class);
- joint structure stiffness in series with the gear (5000 N·m/rad): 600 N·m/rad on joint 1,
  400 N·m/rad on joint 2 (a 3D-printed structure, as the paper's; joint 2 is softer because
  motor 2's torque passes the four-bar's input link and coupler, which the paper names as the
  reason its X direction bends most);
- Coulomb friction 0.5 N·m per joint on the gear side, tanh-smoothed at 0.005 rad/s (so it
  creeps under the PD spring with a time constant of about 0.5 N·m / (Kp · 0.005 rad/s), 0.5-3 s:
  longer than the protocol's settling time, as stiction would be), viscous 0.05 N·m·s/rad, link
  bearings 0.02 N·m·s/rad;
- F/T sensor noise 0.05 N (x, y), the rig's pin at the plant's default 2·10⁵ N/m;
- motor heating 0.0022 °C per (N·m)² per s in the twins' thermal model, so that the AK70-10's
  rated continuous torque (8.3 N·m) settles at 70 °C with the twin's 300 s time constant (the
  twin's default, 0.005, would overheat at the rated torque; the runner cools the motors down
  between tests when they are warm).

``nonideal-drawn`` — the ``nonideal`` rig with its transmission drawn per seed
(:func:`drawn_nonideal_plant`; the identification's test rig: the identification sees only
what the rig measures, never these numbers): per joint, independently and uniformly,
backlash 0.002-0.006 rad, structure stiffness 500-1000 N·m/rad, Coulomb friction
0.3-0.7 N·m, gear-side viscous 0.02-0.08 N·m·s/rad, link bearings 0.01-0.03 N·m·s/rad.

The structure's series compliance makes the rendered joint stiffness k_θ k_s/(k_θ + k_s),
i.e. an experimental stiffness that falls further below the designated one as k grows: the
curved designated-vs-experimental relation of Figs. 13-14. Friction (smoothed, so it relaxes
slowly under the PD spring) and backlash make the out and back branches differ: hysteresis.
"""

from __future__ import annotations

import enum

import numpy as np

from hardware.arm import DEFAULT_GEOMETRY, ArmGeometry
from hardware.rig.sim import SimRigConfig
from hardware.sim import FtSensorParams, PlantParams

__all__ = ["SimPreset", "drawn_nonideal_plant", "sim_rig_config"]


class SimPreset(enum.StrEnum):
    """A named simulated rig."""

    IDEAL = "ideal"
    NONIDEAL = "nonideal"
    NONIDEAL_DRAWN = "nonideal-drawn"


def _pair(rng: np.random.Generator, lo: float, hi: float) -> tuple[float, float]:
    a, b = rng.uniform(lo, hi, size=2)
    return (float(a), float(b))


def drawn_nonideal_plant(seed: int, *, geometry: ArmGeometry = DEFAULT_GEOMETRY) -> PlantParams:
    """The ``nonideal`` plant with its transmission drawn from ``seed`` (module docstring)."""
    rng = np.random.default_rng([0x1DE47, seed])
    return PlantParams(
        geometry=geometry,
        backlash_rad=_pair(rng, 0.002, 0.006),
        link_stiffness_nm_per_rad=_pair(rng, 500.0, 1000.0),
        coulomb_nm=_pair(rng, 0.3, 0.7),
        coulomb_smoothing_rad_per_s=0.005,
        viscous_nm_s_per_rad=_pair(rng, 0.02, 0.08),
        link_viscous_nm_s_per_rad=_pair(rng, 0.01, 0.03),
    )


def sim_rig_config(
    preset: SimPreset, *, geometry: ArmGeometry = DEFAULT_GEOMETRY, seed: int = 0
) -> SimRigConfig:
    """The simulated rig of a preset (see the module docstring for the numbers)."""
    if preset is SimPreset.IDEAL:
        return SimRigConfig(
            plant=PlantParams(geometry=geometry, pin_stiffness_n_per_m=2.0e6),
            sensor=FtSensorParams(force_noise_std_n=(0.0, 0.0, 0.0), torque_noise_std_nm=(0, 0, 0)),
            sensor_seed=seed,
            motor_heating_c_per_nm2_s=0.0,
        )
    if preset is SimPreset.NONIDEAL_DRAWN:
        plant = drawn_nonideal_plant(seed, geometry=geometry)
    else:
        plant = PlantParams(
            geometry=geometry,
            backlash_rad=(0.004, 0.004),
            link_stiffness_nm_per_rad=(600.0, 400.0),
            coulomb_nm=(0.5, 0.5),
            coulomb_smoothing_rad_per_s=0.005,
            viscous_nm_s_per_rad=(0.05, 0.05),
            link_viscous_nm_s_per_rad=(0.02, 0.02),
        )
    return SimRigConfig(
        plant=plant,
        sensor=FtSensorParams(force_noise_std_n=(0.05, 0.05, 0.1)),
        sensor_seed=seed,
        motor_heating_c_per_nm2_s=0.0022,
    )
