"""What the motor protocol does to a command and to a reading (layer: backend mapper, pure numpy).

The control process talks to each motor in MIT-mode frames (``hardware.ak70_10``): the host
sends p_des (16 bit), v_des, Kp, Kd and t_ff (12 bit each) and reads back the position (16 bit),
velocity and torque. Every field is an unsigned code on the motor model's range, encoded by
truncation: u = int((x - lo) (2^n - 1) / (hi - lo)), x = u (hi - lo) / (2^n - 1) + lo.

:class:`CommandGrid` is that quantisation for one arm, in *joint* space (the calibration
q = sign * p_motor + offset applied), vectorised over any leading shape. It repeats the codec's
arithmetic operation by operation (``tests/backend/stiffness/test_wire.py`` holds it to the
codec), so the mapper's predictions see exactly the values the firmware sees.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.ak70_10 import MotorModel, Range, motor_model

FloatArray = NDArray[np.float64]

#: Field widths of the MIT layout (``hardware.ak70_10._codec``): position 16 bit, the rest 12.
P_BITS = 16
V_BITS = 12
K_BITS = 12
T_BITS = 12
#: Velocity codes each side of zero the hybrid law's offset vernier tries (:meth:`vernier`).
VERNIER_CODES = 12
#: The vernier stops at the first (smallest) velocity code whose residual is below this share
#: of a torque code (finer is below anything the position reply lets the host know).
VERNIER_TOLERANCE = 1.0 / 64.0
#: A Kd whose vernier gap is below this share of a torque code is good enough.
VERNIER_GOOD_GAP = 0.05


def _top(bits: int) -> int:
    return (1 << bits) - 1


@functools.lru_cache(maxsize=32)
def _vernier_velocities(vr: Range, half_width: int) -> tuple[float, ...]:
    """The velocity codes' values about zero, ordered by |code offset| (then sign), rad/s:
    the vernier's candidates, so that the first of equal residuals has the smallest |v|."""
    v_top = _top(V_BITS)
    zero = math.floor(-vr.min_value * v_top / vr.span)  # the code 0 rad/s truncates to
    offsets = sorted(range(-half_width, half_width + 1), key=lambda c: (abs(c), c))
    return tuple((c + zero) * (vr.max_value - vr.min_value) / v_top + vr.min_value for c in offsets)


@functools.lru_cache(maxsize=256)
def _decoded_kd(kr: Range, kd_nms_per_rad: float) -> float:
    """The Kd the firmware decodes from ``kd_nms_per_rad`` (12-bit, truncated), N m s/rad."""
    k_top = _top(K_BITS)
    kd = min(max(kd_nms_per_rad, kr.min_value), kr.max_value)
    ukd = min(
        max(math.floor((kd - kr.min_value) * k_top / (kr.max_value - kr.min_value)), 0), k_top
    )
    return ukd * (kr.max_value - kr.min_value) / k_top + kr.min_value


def code_of(x: ArrayLike, rng: Range, bits: int) -> FloatArray:
    """The codec's code of ``x`` (clamped to ``rng`` first), as floats; shape of ``x``."""
    lo, hi, top = rng.min_value, rng.max_value, _top(bits)
    xc = np.minimum(np.maximum(np.asarray(x, dtype=np.float64), lo), hi)
    return np.minimum(np.maximum(np.floor((xc - lo) * top / (hi - lo)), 0.0), float(top))


def value_of(u: ArrayLike, rng: Range, bits: int) -> FloatArray:
    """The value the firmware decodes from code ``u``: u (hi - lo) / (2^n - 1) + lo."""
    lo, hi = rng.min_value, rng.max_value
    return np.asarray(u, dtype=np.float64) * (hi - lo) / _top(bits) + lo


def quantise(x: ArrayLike, rng: Range, bits: int) -> FloatArray:
    """decode(encode(x)): what arrives at the other end of the wire."""
    return value_of(code_of(x, rng, bits), rng, bits)


@dataclass(frozen=True, slots=True)
class CommandGrid:
    """The protocol's quantisation for both joints of one arm.

    Attributes:
        model: the motors' range table (the configured model, e.g. AK70-10).
        signs: per joint, +1 or -1 (joint angle = sign * motor angle + offset).
        offsets_rad: per joint, the joint angle when the motor reads zero, rad. It sets where
            the 16-bit position grid falls in joint space (its phase).
        rate_hz: the control loop's rate (the host updates its part of the law once a cycle).
    """

    model: MotorModel = field(default_factory=lambda: motor_model("AK70-10"))
    signs: tuple[int, int] = (1, 1)
    offsets_rad: tuple[float, float] = (0.0, 0.0)
    rate_hz: float = 500.0

    def __post_init__(self) -> None:
        if any(s not in (1, -1) for s in self.signs):
            raise ValueError(f"signs must be +1 or -1, got {self.signs}")
        if not all(math.isfinite(o) for o in self.offsets_rad):
            raise ValueError("offsets_rad must be finite")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError("rate_hz must be a positive number")

    # ------------------------------------------------------------------ quanta

    @property
    def p_quantum_rad(self) -> float:
        """One code of the position fields (command and reply), rad."""
        return self.model.p_rad.span / _top(P_BITS)

    @property
    def t_quantum_nm(self) -> float:
        """One code of the feed-forward torque field, N m."""
        return self.model.t_nm.span / _top(T_BITS)

    @property
    def v_quantum_rad_per_s(self) -> float:
        """One code of the velocity fields, rad/s."""
        return self.model.v_rad_per_s.span / _top(V_BITS)

    @property
    def kp_quantum_nm_per_rad(self) -> float:
        """One code of the Kp field, N m/rad."""
        return self.model.kp_nm_per_rad.span / _top(K_BITS)

    @property
    def period_s(self) -> float:
        """The control period, s."""
        return 1.0 / self.rate_hz

    @property
    def _s(self) -> FloatArray:
        return np.asarray(self.signs, dtype=np.float64)

    @property
    def _off(self) -> FloatArray:
        return np.asarray(self.offsets_rad, dtype=np.float64)

    # ------------------------------------------------------------------ joint <-> motor

    def motor_q_rad(self, q_rad: ArrayLike) -> FloatArray:
        """Motor output-shaft angle of a joint angle: sign (q - offset), shape (..., 2)."""
        return self._s * (np.asarray(q_rad, dtype=np.float64) - self._off)

    def joint_q_rad(self, p_motor_rad: ArrayLike) -> FloatArray:
        """Joint angle of a motor angle: sign p + offset, shape (..., 2)."""
        return self._s * np.asarray(p_motor_rad, dtype=np.float64) + self._off

    # ------------------------------------------------------------------ the wire

    def reply_q_rad(self, q_rad: ArrayLike) -> FloatArray:
        """The joint angle the host reads back when the joint is at ``q_rad`` (16-bit reply)."""
        return self.joint_q_rad(quantise(self.motor_q_rad(q_rad), self.model.p_rad, P_BITS))

    def reply_tau_nm(self, tau_nm: ArrayLike) -> FloatArray:
        """The joint torque the host reads back for a motor torque (12-bit reply), N m."""
        motor = self._s * np.asarray(tau_nm, dtype=np.float64)
        return self._s * quantise(motor, self.model.t_nm, T_BITS)

    def reply_cell_centre_rad(self, q_reply_rad: ArrayLike) -> FloatArray:
        """The middle of the position cell a reply stands for (the truncation puts the true
        angle between the code and the next one, on the motor's side)."""
        return np.asarray(q_reply_rad, dtype=np.float64) + 0.5 * self._s * self.p_quantum_rad

    def command_q_rad(self, q_des_rad: ArrayLike) -> FloatArray:
        """The p_des (joint side) the firmware decodes from a command's ``q_des_rad``."""
        return self.joint_q_rad(quantise(self.motor_q_rad(q_des_rad), self.model.p_rad, P_BITS))

    def command_kp(self, kp_nm_per_rad: ArrayLike) -> FloatArray:
        """The Kp the firmware decodes, N m/rad."""
        return quantise(kp_nm_per_rad, self.model.kp_nm_per_rad, K_BITS)

    def command_kd(self, kd_nms_per_rad: ArrayLike) -> FloatArray:
        """The Kd the firmware decodes, N m s/rad."""
        return quantise(kd_nms_per_rad, self.model.kd_nms_per_rad, K_BITS)

    def command_tau_ff_nm(self, tau_ff_nm: ArrayLike) -> FloatArray:
        """The feed-forward (joint side) the firmware decodes from ``tau_ff_nm``, N m."""
        motor = self._s * np.asarray(tau_ff_nm, dtype=np.float64)
        return self._s * quantise(motor, self.model.t_nm, T_BITS)

    def vernier(
        self, offset_nm: ArrayLike, kd_nms_per_rad: ArrayLike, *, half_width: int = VERNIER_CODES
    ) -> tuple[FloatArray, FloatArray]:
        """The (qd_des, tau_ff) to send so that, at rest, Kd^ qd_des^ + tau_ff^ is nearest to
        ``offset_nm`` (joint side, N m, (..., 2)).

        At rest the firmware's Kd^ (v_des^ - v) + t_ff^ is a constant torque: the 12-bit
        velocity field, scaled by the decoded Kd^, is a vernier on the 12-bit torque field
        (their steps Kd^ dv and dt are incommensurate), so a few velocity codes about zero give
        a much finer offset than t_ff's own step. Candidates: the ``half_width`` velocity codes
        each side of zero; each takes the nearest torque code; the smallest residual wins
        (the smallest |qd_des| among those within ``VERNIER_TOLERANCE`` of a torque code, if
        any, wins outright). Both values are returned as the middle of their codes,
        so the firmware's truncation decodes exactly the chosen ones. Never the outermost codes.
        """
        want = np.asarray(offset_nm, dtype=np.float64)[..., None]
        kd_hat = self.command_kd(kd_nms_per_rad)[..., None]
        vr, tr = self.model.v_rad_per_s, self.model.t_nm
        v_top, t_top = _top(V_BITS), _top(T_BITS)
        zero = math.floor(-vr.min_value * v_top / vr.span)  # the code 0 rad/s truncates to
        # candidates ordered by |code offset|, so that argmin's first hit is the smallest |v|
        offsets = sorted(range(-half_width, half_width + 1), key=lambda c: (abs(c), c))
        v = value_of(np.asarray(offsets, dtype=np.float64) + zero, vr, V_BITS)  # (C,)
        rest = want - kd_hat * v  # (..., 2, C); the grids are symmetric: either sign's side
        u = np.clip(np.round((rest - tr.min_value) * t_top / tr.span), 1.0, t_top - 1.0)
        t = u * tr.span / t_top + tr.min_value
        err = np.abs(rest - t)
        err = np.where(err <= VERNIER_TOLERANCE * self.t_quantum_nm, 0.0, err)
        best = np.argmin(err, axis=-1)[..., None]
        v_best = np.take_along_axis(np.broadcast_to(v, t.shape), best, axis=-1)[..., 0]
        t_best = np.take_along_axis(t, best, axis=-1)[..., 0]
        s = self._s
        return (
            v_best + 0.5 * s * self.v_quantum_rad_per_s,
            t_best + 0.5 * s * self.t_quantum_nm,
        )

    def vernier_pair(
        self,
        offset_nm: tuple[float, float],
        kd_nms_per_rad: tuple[float, float],
        *,
        half_width: int = VERNIER_CODES,
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """:meth:`vernier` for one command of two joints, in plain floats (the control loop's
        path: no array overhead), the same arithmetic in the same order:
        ``((qd_des_1, qd_des_2), (tau_ff_1, tau_ff_2))``."""
        # Every cycle (HybridController): the candidates and the decoded Kd are cached per
        # model and gain, and the inner loop works on local floats only (the same arithmetic
        # in the same order as vernier(): tests/backend/stiffness/test_wire.py).
        tr = self.model.t_nm
        vs = _vernier_velocities(self.model.v_rad_per_s, half_width)
        t_min, t_span, t_top = tr.min_value, tr.span, float(_top(T_BITS))
        u_max = t_top - 1.0
        tol = VERNIER_TOLERANCE * self.t_quantum_nm
        out_v: list[float] = []
        out_t: list[float] = []
        for j in (0, 1):
            kd_hat = _decoded_kd(self.model.kd_nms_per_rad, kd_nms_per_rad[j])
            want = offset_nm[j]
            best_err, best_v, best_t = math.inf, 0.0, 0.0
            for v in vs:
                rest = want - kd_hat * v
                u = float(round((rest - t_min) * t_top / t_span))
                u = 1.0 if u < 1.0 else (u_max if u > u_max else u)
                t = u * t_span / t_top + t_min
                err = abs(rest - t)
                if err <= tol:
                    best_v, best_t = v, t
                    break
                if err < best_err:
                    best_err, best_v, best_t = err, v, t
            sign = self.signs[j]
            out_v.append(best_v + 0.5 * sign * self.v_quantum_rad_per_s)
            out_t.append(best_t + 0.5 * sign * self.t_quantum_nm)
        return (out_v[0], out_v[1]), (out_t[0], out_t[1])

    def firmware_torque_nm(
        self,
        q_rad: ArrayLike,
        *,
        q_des_rad: ArrayLike,
        kp_nm_per_rad: ArrayLike,
        kd_nms_per_rad: ArrayLike,
        tau_ff_nm: ArrayLike,
        qd_des_rad_per_s: ArrayLike = 0.0,
    ) -> FloatArray:
        """The static torque the firmware renders at rest at the true joint angle ``q_rad``
        for a command (joint side, the values as sent): Kp^ (p_des^ - p) + Kd^ v_des^ + t_ff^,
        saturated to the model's torque range. Shapes broadcast, (..., 2)."""
        q = np.asarray(q_rad, dtype=np.float64)
        s = self._s
        p = self.motor_q_rad(q)
        p_des = quantise(self.motor_q_rad(q_des_rad), self.model.p_rad, P_BITS)
        kp = self.command_kp(kp_nm_per_rad)
        kd = self.command_kd(kd_nms_per_rad)
        v_des = quantise(
            s * np.asarray(qd_des_rad_per_s, dtype=np.float64), self.model.v_rad_per_s, V_BITS
        )
        t_ff = quantise(s * np.asarray(tau_ff_nm, dtype=np.float64), self.model.t_nm, T_BITS)
        rng = self.model.t_nm
        tau_motor = np.clip(kp * (p_des - p) + kd * v_des + t_ff, rng.min_value, rng.max_value)
        return np.asarray(s * tau_motor, dtype=np.float64)

    def with_offsets(self, offsets_rad: tuple[float, float]) -> CommandGrid:
        """The same grid with another encoder phase (offsets), e.g. to sample sub-code
        positions."""
        return CommandGrid(self.model, self.signs, offsets_rad, self.rate_hz)


DEFAULT_GRID = CommandGrid()
"""AK70-10 motors, identity calibration, 500 Hz: the simulated arm and the validation rig."""


def vernier_gap(
    grid: CommandGrid, kd_nms_per_rad: float, *, half_width: int = VERNIER_CODES
) -> float:
    """The largest offset error the vernier can leave with this Kd, N m: half the largest gap
    between the offsets Kd^ v_des^ + t_ff^ reachable with the candidate velocity codes (modulo
    one torque code). Small when Kd^ dv and dt are incommensurate; a torque code's half when Kd^
    dv is a whole number of torque codes (on the AK70-10, dv = 2 dt: Kd^ = 0.5, 1.0, ...)."""
    kd_hat = float(grid.command_kd(kd_nms_per_rad))
    step = kd_hat * grid.v_quantum_rad_per_s / grid.t_quantum_nm
    res = np.sort(np.mod(step * np.arange(-half_width, half_width + 1), 1.0))
    gaps = np.diff(np.concatenate((res, [res[0] + 1.0])))
    return float(0.5 * np.max(gaps) * grid.t_quantum_nm)


def vernier_friendly_kd(
    grid: CommandGrid, kd_nms_per_rad: FloatArray, *, max_codes: int = 40
) -> FloatArray:
    """Per joint, the Kd nearest the given one (within ``max_codes`` codes, about 0.05 N m s/rad
    on the AK70-10) whose vernier leaves a gap (:func:`vernier_gap`) below
    ``VERNIER_GOOD_GAP`` torque codes, else the best within reach, as the middle of its code.
    A zero Kd stays zero. Shape (2,)."""
    rng = grid.model.kd_nms_per_rad
    q = rng.span / _top(K_BITS)
    out = []
    for kd in np.asarray(kd_nms_per_rad, dtype=np.float64):
        u0 = float(code_of(kd, rng, K_BITS))
        if u0 <= 0.0:
            out.append(float(kd))
            continue
        best = (math.inf, u0)
        for j in sorted(range(-max_codes, max_codes + 1), key=lambda c: (abs(c), c)):
            u = u0 + j
            if not 1.0 <= u <= _top(K_BITS) - 1.0:
                continue
            gap = vernier_gap(grid, float(value_of(u, rng, K_BITS)) + 0.5 * q)
            if gap < best[0]:
                best = (gap, u)
            if gap <= VERNIER_GOOD_GAP * grid.t_quantum_nm:
                break
        out.append(float(value_of(best[1], rng, K_BITS)) + 0.5 * q)
    return np.asarray(out)
