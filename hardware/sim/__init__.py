"""The simulator: arm plant and sensors the motor-firmware twins drive (layer: hardware, simulator).

Public surface of the plant and the force/torque sensor; implementation in the modules.
"""

from hardware.sim.ft_sensor import FtSensor, FtSensorParams, Wrench
from hardware.sim.plant import (
    ArmPlant,
    InertiaConstants,
    Integrator,
    MotorPair,
    MotorTorqueLaw,
    PlantError,
    PlantParams,
    PlantState,
    SettleTimeoutError,
    TorqueFn,
    coriolis_nm,
    mass_matrix,
    settle,
    static_equilibrium,
)

__all__ = [
    "ArmPlant",
    "FtSensor",
    "FtSensorParams",
    "InertiaConstants",
    "Integrator",
    "MotorPair",
    "MotorTorqueLaw",
    "PlantError",
    "PlantParams",
    "PlantState",
    "SettleTimeoutError",
    "TorqueFn",
    "Wrench",
    "coriolis_nm",
    "mass_matrix",
    "settle",
    "static_equilibrium",
]
