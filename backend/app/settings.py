"""Service settings (layer: backend app edge). Read once at start-up, then passed down.

Every setting comes from an environment variable with the prefix ``REHAB_`` (for example
``REHAB_PORT=8001``) or from the keyword arguments of :class:`Settings`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from backend.stiffness import AK70_10, ClinicCaps, MotorLimits
from hardware.arm import ArmGeometry

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Settings(BaseSettings):
    """Typed service settings; unsafe values are refused when the object is built."""

    model_config = SettingsConfigDict(env_prefix="REHAB_", extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)

    # Arm geometry (SI).
    l1_m: PositiveFloat = 0.275
    l2_m: PositiveFloat = 0.240

    # Actuator limits (AK70-10 defaults) and clinic caps.
    kp_max_nm_per_rad: PositiveFloat = AK70_10.kp_max_nm_per_rad
    kd_max_nms_per_rad: PositiveFloat = AK70_10.kd_max_nms_per_rad
    torque_peak_nm: PositiveFloat = AK70_10.torque_peak_nm
    torque_continuous_nm: PositiveFloat | None = None
    clinic_k_max_n_per_m: PositiveFloat = ClinicCaps().k_max_n_per_m
    clinic_force_max_n: PositiveFloat = ClinicCaps().force_max_n
    clinic_min_singularity_margin_rad: PositiveFloat = ClinicCaps().min_singularity_margin_rad

    # Largest workspace map the REST API computes in one request (grid points).
    max_map_points: int = Field(default=40_000, ge=1, le=1_000_000)

    def geometry(self) -> ArmGeometry:
        """The arm geometry these settings describe."""
        return ArmGeometry(l1_m=self.l1_m, l2_m=self.l2_m)

    def motor_limits(self) -> tuple[MotorLimits, MotorLimits]:
        """Both actuators' limits."""
        m = MotorLimits(
            kp_max_nm_per_rad=self.kp_max_nm_per_rad,
            kd_max_nms_per_rad=self.kd_max_nms_per_rad,
            torque_peak_nm=self.torque_peak_nm,
            torque_continuous_nm=self.torque_continuous_nm,
        )
        return (m, m)

    def clinic_caps(self) -> ClinicCaps:
        """The clinic-wide caps."""
        return ClinicCaps(
            k_max_n_per_m=self.clinic_k_max_n_per_m,
            force_max_n=self.clinic_force_max_n,
            min_singularity_margin_rad=self.clinic_min_singularity_margin_rad,
        )
