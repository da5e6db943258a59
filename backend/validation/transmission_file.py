"""The identified transmission on disk, beside the robot's commissioning file (layer: backend
validation, file edge; pydantic only here).

``transmission.json`` (:class:`TransmissionFile`) holds what
:func:`backend.validation.identification.identify_transmission` found: per joint the
compliance, backlash and friction with the fit's evidence, the identification protocol, the
rig it ran on and when. :func:`load_transmission` reads it back into the mapper's value
(:class:`backend.stiffness.compensated.Transmission`); nothing reads it by itself: start-up
passes the path (settings) and hands the value down.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from backend.stiffness.compensated import JointTransmission, Transmission
from backend.validation.identification import IdentificationResult

__all__ = [
    "JointTransmissionModel",
    "TransmissionFile",
    "load_transmission",
    "save_transmission",
    "transmission_file",
]


class JointTransmissionModel(BaseModel):
    """One joint's identified transmission and the fit's evidence (SI)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    compliance_rad_per_nm: float = Field(ge=0.0, allow_inf_nan=False)
    backlash_rad: float = Field(ge=0.0, allow_inf_nan=False)
    coulomb_nm: float = Field(ge=0.0, allow_inf_nan=False)
    viscous_nm_s_per_rad: float = Field(ge=0.0, allow_inf_nan=False)
    compliance_stderr_rad_per_nm: float | None = None
    deflection_rms_rad: float | None = None
    friction_rms_nm: float | None = None
    n_deflection: int | None = None
    n_friction: int | None = None
    torque_range_nm: float | None = None

    def value(self) -> JointTransmission:
        """The mapper's value."""
        return JointTransmission(
            compliance_rad_per_nm=self.compliance_rad_per_nm,
            backlash_rad=self.backlash_rad,
            coulomb_nm=self.coulomb_nm,
            viscous_nm_s_per_rad=self.viscous_nm_s_per_rad,
        )


class TransmissionFile(BaseModel):
    """``transmission.json``: the robot's identified transmission (format 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal[1] = 1
    identified_at: str
    rig: dict[str, Any] = Field(default_factory=dict)
    protocol: dict[str, Any] = Field(default_factory=dict)
    rig_time_s: float | None = None
    joints: tuple[JointTransmissionModel, JointTransmissionModel]

    def value(self) -> Transmission:
        """The mapper's value."""
        return Transmission((self.joints[0].value(), self.joints[1].value()))


def transmission_file(
    result: IdentificationResult, *, rig: dict[str, Any] | None = None
) -> TransmissionFile:
    """The file's content for an identification result."""
    return TransmissionFile(
        identified_at=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        rig=dict(rig or {}),
        protocol=result.protocol.to_json(),
        rig_time_s=result.rig_time_s,
        joints=(
            JointTransmissionModel(**_without(result.joints[0].to_json(), "stiffness_nm_per_rad")),
            JointTransmissionModel(**_without(result.joints[1].to_json(), "stiffness_nm_per_rad")),
        ),
    )


def _without(data: dict[str, Any], key: str) -> dict[str, Any]:
    return {k: v for k, v in data.items() if k != key}


def save_transmission(path: Path, content: TransmissionFile) -> Path:
    """Write ``content`` to ``path`` (a temporary name, then renamed). Returns ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(content.model_dump_json(indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_transmission(path: Path) -> Transmission:
    """Read ``transmission.json``.

    Raises:
        FileNotFoundError: no such file.
        pydantic.ValidationError: not a valid transmission file (the message names the field).
    """
    return TransmissionFile.model_validate_json(path.read_text(encoding="utf-8")).value()
