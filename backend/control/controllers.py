"""Joint-space controllers and the ramped mode manager (layer: backend control process).

Modes (:class:`ControlMode`):

- ``SAFE`` — all gains and feed-forward zero.
- ``HOLD`` — hold the pose measured when HOLD was entered, with modest gains.
- ``STIFFNESS_KP`` — the ``paper``/``secant`` gains as Kp about q0 (the firmware renders them).
- ``STIFFNESS_HYBRID`` — Kp = the diagonal gains about q0, plus every cycle the feed-forward
  (τ_ff and a small v_des, through Kd) that makes the motor's torque at rest
  τ_target(q~) − Kp^ ⊙ (q0^ − q~) + Kp^ ⊙ (q0^ − q) (q~ the middle of the position reply's cell,
  ^ the values the firmware decodes): :func:`backend.stiffness.hybrid.hybrid_command`, the law
  the mapper's command-path prediction evaluates (:mod:`backend.stiffness.command_path`).

Ramps (SAFETY.md rule 5): every change is blended over ``ControllerConfig.ramp_s`` with a
smoothstep weight s(t) ∈ [0, 1]. The blend of two MIT commands A and B is the command whose
torque is exactly (1 − s)·τ_A(q, q̇) + s·τ_B(q, q̇) at every state (:func:`blend`), so a ramp
never steps the torque. A **mode switch** ramps from the zero command (never from the previous
mode's command); a **prescription change within a stiffness mode** ramps from the previous
prescription's live law to the new one. Going to SAFE is immediate (it is the safe state).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np

from backend.control.arm import JointCommand
from backend.control.config import ControllerConfig, Pair
from backend.control.estimator import ArmState
from backend.stiffness import Method
from backend.stiffness.hybrid import hybrid_command_pair
from backend.stiffness.wire import DEFAULT_GRID, CommandGrid
from hardware.arm import ArmGeometry

if TYPE_CHECKING:
    from backend.control.exercise import ExerciseController

__all__ = [
    "ControlMode",
    "Controller",
    "HoldController",
    "HybridController",
    "KpController",
    "ModeManager",
    "Prescription",
    "SafeController",
    "blend",
    "smoothstep",
]


class ControlMode(enum.StrEnum):
    """The active controller."""

    SAFE = "safe"
    HOLD = "hold"
    STIFFNESS_KP = "stiffness_kp"
    STIFFNESS_HYBRID = "stiffness_hybrid"


@dataclass(frozen=True, slots=True)
class Prescription:
    """A mapped stiffness prescription, as the mapper produced it (SI, base frame).

    Attributes:
        q0_rad: reference configuration, rad.
        k_n_per_m: target Cartesian stiffness, rows of the 2x2 SPD matrix, N/m.
        method: the mapping method (HYBRID → STIFFNESS_HYBRID, else STIFFNESS_KP).
        kp_nm_per_rad: joint stiffness gains from the mapper, N m/rad.
        kd_nms_per_rad: joint damping gains from the mapper, N m s/rad.
        d_m: the predicted endpoint displacement the gains were mapped for, m.
    """

    q0_rad: Pair
    k_n_per_m: tuple[Pair, Pair]
    method: Method
    kp_nm_per_rad: Pair
    kd_nms_per_rad: Pair
    d_m: Pair

    @property
    def mode(self) -> ControlMode:
        """The controller this prescription runs in."""
        return (
            ControlMode.STIFFNESS_HYBRID
            if self.method is Method.HYBRID
            else (ControlMode.STIFFNESS_KP)
        )

    def values(self) -> tuple[float, ...]:
        """Every number of the prescription (for finiteness checks)."""
        return (
            *self.q0_rad,
            *self.k_n_per_m[0],
            *self.k_n_per_m[1],
            *self.kp_nm_per_rad,
            *self.kd_nms_per_rad,
            *self.d_m,
        )


class Controller(Protocol):
    """Maps a state estimate to a joint command."""

    @property
    def mode(self) -> ControlMode: ...

    def command(self, state: ArmState) -> JointCommand: ...


class SafeController:
    """All gains and feed-forward zero."""

    mode = ControlMode.SAFE

    def command(self, state: ArmState) -> JointCommand:
        """The zero command."""
        return JointCommand.zero()


class HoldController:
    """Hold a fixed pose with modest gains."""

    mode = ControlMode.HOLD

    def __init__(self, q_hold_rad: Pair, kp_nm_per_rad: Pair, kd_nms_per_rad: Pair) -> None:
        self._cmd = JointCommand(
            q_des_rad=q_hold_rad, kp_nm_per_rad=kp_nm_per_rad, kd_nms_per_rad=kd_nms_per_rad
        )

    @property
    def q_hold_rad(self) -> Pair:
        """The held pose, rad."""
        return self._cmd.q_des_rad

    def command(self, state: ArmState) -> JointCommand:
        """Kp about the held pose, Kd towards rest."""
        return self._cmd


class KpController:
    """``paper``/``secant``: the mapper's gains as the firmware's Kp about q0."""

    mode = ControlMode.STIFFNESS_KP

    def __init__(self, prescription: Prescription) -> None:
        self.prescription = prescription
        self._cmd = JointCommand(
            q_des_rad=prescription.q0_rad,
            kp_nm_per_rad=prescription.kp_nm_per_rad,
            kd_nms_per_rad=prescription.kd_nms_per_rad,
        )

    def command(self, state: ArmState) -> JointCommand:
        """Constant gains about q0."""
        return self._cmd


class HybridController:
    """``hybrid``: diagonal Kp about q0 plus the per-cycle feed-forward (STIFFNESS.md)."""

    mode = ControlMode.STIFFNESS_HYBRID

    def __init__(
        self, geometry: ArmGeometry, prescription: Prescription, grid: CommandGrid = DEFAULT_GRID
    ) -> None:
        self.prescription = prescription
        self._geometry = geometry
        self._grid = grid
        self._k = np.asarray(prescription.k_n_per_m, dtype=np.float64)
        self._q0 = np.asarray(prescription.q0_rad, dtype=np.float64)
        kp = np.asarray(prescription.kp_nm_per_rad, dtype=np.float64)
        self._decoded = (grid.command_kp(kp), grid.command_q_rad(self._q0))

    def command(self, state: ArmState) -> JointCommand:
        """Kp about q0 and the feed-forward rendering τ_target about the measured q."""
        p = self.prescription
        qd, tau = hybrid_command_pair(
            self._geometry,
            self._grid,
            self._k,
            self._q0,
            self._decoded,
            p.kd_nms_per_rad,
            state.q_rad,
        )
        return JointCommand(
            q_des_rad=p.q0_rad,
            qd_des_rad_per_s=qd,
            kp_nm_per_rad=p.kp_nm_per_rad,
            kd_nms_per_rad=p.kd_nms_per_rad,
            tau_ff_nm=tau,
        )


def smoothstep(x: float) -> float:
    """3x² − 2x³ on [0, 1] (clamped): zero slope at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def blend(a: JointCommand, b: JointCommand, s: float) -> JointCommand:
    """The command whose torque is (1 − s) τ_a + s τ_b at every (q, q̇).

    Kp, Kd and τ_ff blend linearly; the setpoints are the gain-weighted means (where both gains
    are zero the setpoint does not matter and ``b``'s is used).
    """
    if s <= 0.0:
        return a
    if s >= 1.0:
        return b
    r = 1.0 - s

    def mix(x: Pair, y: Pair) -> Pair:
        return (r * x[0] + s * y[0], r * x[1] + s * y[1])

    def weighted(ga: Pair, xa: Pair, gb: Pair, xb: Pair, g: Pair) -> Pair:
        out = [
            (r * ga[i] * xa[i] + s * gb[i] * xb[i]) / g[i] if g[i] > 0.0 else xb[i] for i in (0, 1)
        ]
        return (out[0], out[1])

    kp = mix(a.kp_nm_per_rad, b.kp_nm_per_rad)
    kd = mix(a.kd_nms_per_rad, b.kd_nms_per_rad)
    return JointCommand(
        q_des_rad=weighted(a.kp_nm_per_rad, a.q_des_rad, b.kp_nm_per_rad, b.q_des_rad, kp),
        qd_des_rad_per_s=weighted(
            a.kd_nms_per_rad, a.qd_des_rad_per_s, b.kd_nms_per_rad, b.qd_des_rad_per_s, kd
        ),
        kp_nm_per_rad=kp,
        kd_nms_per_rad=kd,
        tau_ff_nm=mix(a.tau_ff_nm, b.tau_ff_nm),
    )


class _Frozen:
    """A ramp frozen at weight s (what a new ramp starts from when it interrupts one)."""

    def __init__(self, a: Controller, b: Controller, s: float) -> None:
        self._a, self._b, self._s = a, b, s
        self.mode = b.mode

    def command(self, state: ArmState) -> JointCommand:
        return blend(self._a.command(state), self._b.command(state), self._s)


class ModeManager:
    """The active controller and its ramp.

    Args:
        geometry: the arm (for the hybrid law).
        config: ramp duration and HOLD gains.
        grid: the motors' protocol quantisation (model, calibration signs) for the hybrid law.
    """

    def __init__(
        self, geometry: ArmGeometry, config: ControllerConfig, *, grid: CommandGrid = DEFAULT_GRID
    ) -> None:
        self._geometry = geometry
        self._config = config
        self._grid = grid
        self._from: Controller = SafeController()
        self._to: Controller = SafeController()
        self._t0_s = 0.0
        self._s = 1.0

    @property
    def mode(self) -> ControlMode:
        """The mode being run (or ramped into)."""
        return self._to.mode

    @property
    def ramp_progress(self) -> float:
        """Ramp weight of the latest cycle, 0…1 (1: settled)."""
        return self._s

    @property
    def prescription(self) -> Prescription | None:
        """The active prescription (stiffness modes, with or without an exercise), else
        ``None``."""
        to: object = self._to
        prescription = getattr(to, "prescription", None)
        return prescription if isinstance(prescription, Prescription) else None

    @property
    def exercise(self) -> ExerciseController | None:
        """The running exercise controller (see :mod:`backend.control.exercise`), else None."""
        to = self._to
        return cast("ExerciseController", to) if getattr(to, "runner", None) is not None else None

    def start_exercise(self, exercise: ExerciseController, now_s: float) -> None:
        """Ramp from the live prescription law into an exercise on it (same mode)."""
        start: Controller = _Frozen(self._from, self._to, self._s) if self._s < 1.0 else self._to
        if start.mode is not exercise.mode:
            start = SafeController()
        self._start(start, exercise, now_s)

    def to_safe(self) -> None:
        """SAFE at once, no ramp (the supervisor's path to the safe state)."""
        self._from = self._to = SafeController()
        self._s = 1.0

    def start_hold(self, state: ArmState, now_s: float) -> None:
        """Ramp from the zero command into HOLD at the measured pose."""
        cfg = self._config
        hold = HoldController(state.q_rad, cfg.hold_kp_nm_per_rad, cfg.hold_kd_nms_per_rad)
        self._start(SafeController(), hold, now_s)

    def set_prescription(self, prescription: Prescription, now_s: float) -> None:
        """Ramp into a prescription: from the live previous law if the mode is unchanged, else
        from the zero command."""
        new: Controller = (
            HybridController(self._geometry, prescription, self._grid)
            if prescription.mode is ControlMode.STIFFNESS_HYBRID
            else KpController(prescription)
        )
        if self._to.mode is new.mode:
            start: Controller = (
                _Frozen(self._from, self._to, self._s) if self._s < 1.0 else (self._to)
            )
        else:
            start = SafeController()
        self._start(start, new, now_s)

    def _start(self, start: Controller, target: Controller, now_s: float) -> None:
        self._from, self._to, self._t0_s, self._s = start, target, now_s, 0.0

    def command(self, state: ArmState, now_s: float) -> JointCommand:
        """This cycle's command (the ramp advances with ``now_s``, monotonic s)."""
        if self._s < 1.0:
            self._s = smoothstep((now_s - self._t0_s) / self._config.ramp_s)
            if self._s >= 1.0:
                self._from = self._to
        to_cmd = self._to.command(state)
        if self._s >= 1.0:
            return to_cmd
        return blend(self._from.command(state), to_cmd, self._s)
