"""Dynamics of the 2-DOF planar arm: the simulated plant (layer: hardware, simulator; pure numpy).

The plant is what the motor-firmware twins drive: each physics sub-step they call
``plant.step(tau_nm, dt_s)`` with the two output-shaft torques and read ``plant.motor_state()``,
the angles and velocities the motor encoders report (output side of the 10:1 gear), or, on the
hot path, hand a plain-float torque law to ``plant.advance(law, steps=n, dt_s=dt)``, which runs
the same arithmetic for n sub-steps without arrays or snapshots. Conventions
are those of :mod:`hardware.arm.geometry`: base frame X right / Y forward, the horizontal plane
(no gravity), SI units, and generalised coordinates q = (theta1, theta2), the two **absolute**
joint angles (theta1 of link 1 from +X, theta2 of link 2 from +Y, both counter-clockwise).

Bodies (link side)
------------------
Link 2 is driven by motor 2 through a parallelogram four-bar: a crank (the input link, length
``a = geometry.input_link_m``) on motor 2's axis, parallel to link 2's rear extension, and a
coupler parallel to link 1. Every body therefore either rotates with theta1, rotates with theta2
or translates on a path set by both, and motor i's torque acts directly on q_i. With
e(α) = (cos α, sin α), e⊥(α) = (−sin α, cos α), l1, l2 the link lengths and Δ = theta1 − theta2:

- link 1 (mass m1, centre of mass at lc1 along it, inertia I1 about its centre of mass):
  v = lc1·θ̇1·e⊥(θ1), ω = θ̇1;
- link 2 (m2, lc2 from the elbow towards the endpoint, I2): its direction is e(θ2 + π/2), so
  v = l1·θ̇1·e⊥(θ1) + lc2·θ̇2·e⊥(θ2 + π/2), ω = θ̇2;
- the endpoint mass me (handle, pin bearing) is a point on link 2 at l2;
- the crank rotates about the base axis at ψ = θ2 − π/2 + θ0 (θ0 = ``fourbar_offset_rad``,
  taken counter-clockwise from −Y; the sign only matters for the small coupler term), inertia
  Ic about the axis;
- the coupler (mc, centre at its middle, Ik about it) joins the crank tip to link 2's rear
  extension and stays parallel to link 1: v = a·θ̇2·e⊥(ψ) + (l1/2)·θ̇1·e⊥(θ1), ω = θ̇1.

Mass matrix
-----------
T = Σ ½ m|v|² + ½ I ω². Using e⊥(α)·e⊥(β) = cos(α − β):
e⊥(θ1)·e⊥(θ2 + π/2) = cos(Δ − π/2) = sin Δ and e⊥(ψ)·e⊥(θ1) = cos(θ2 − θ1 − π/2 + θ0) =
−sin(Δ − θ0). Collecting T = ½ q̇ᵀ M(q) q̇ gives M = [[A1, h(Δ)], [h(Δ), A2]] with

- A1 = I1 + m1 lc1² + (m2 + me) l1² + mc l1²/4 + Ik,
- A2 = I2 + m2 lc2² + me l2² + mc a² + Ic,
- h(Δ) = (m2 lc2 + me l2) l1 sin Δ − mc a (l1/2) sin(Δ − θ0) = hs sin Δ + hc cos Δ,
  hs = (m2 lc2 + me l2) l1 − mc a (l1/2) cos θ0, hc = mc a (l1/2) sin θ0.

With a rigid transmission the rotor inertia reflected through the gear, N² J_rotor, is added to
each diagonal entry. At the zero pose (links perpendicular) h = hc ≈ 0: the joints are almost
inertially decoupled there, which is why the paper picked it.

Coriolis and centrifugal terms
------------------------------
Lagrange's equations with ∂Δ/∂θ1 = 1, ∂Δ/∂θ2 = −1 and h' = dh/dΔ = hs cos Δ − hc sin Δ:
d/dt(∂T/∂θ̇1) − ∂T/∂θ1 = A1 θ̈1 + h θ̈2 + h'(θ̇1 − θ̇2)θ̇2 − h' θ̇1 θ̇2 = A1 θ̈1 + h θ̈2 − h' θ̇2²,
d/dt(∂T/∂θ̇2) − ∂T/∂θ2 = h θ̈1 + A2 θ̈2 + h'(θ̇1 − θ̇2)θ̇1 + h' θ̇1 θ̇2 = h θ̈1 + A2 θ̈2 + h' θ̇1².
So M(q) q̈ + c(q, q̇) = τ with c = (−h' θ̇2², h' θ̇1²): with absolute angles there are only
centrifugal terms, no θ̇1θ̇2 product.

Transmission, friction, external forces
---------------------------------------
- Rigid (default): motor and link share q; τ_motor + τ_friction(q̇) + Jᵀ f = M q̈ + c.
- Elastic (``backlash_rad > 0`` or a finite ``link_stiffness_nm_per_rad``): the motor side
  (output-shaft angle q_m, inertia N² J_rotor) and the link side are separate states coupled per
  joint by τ_t = k_t·dz(q_m − q) + c_t·(q̇_m − q̇) while in contact, where dz is a dead zone of
  total width ``backlash_rad`` and k_t is the series stiffness of the gear mesh and the link
  (exact for springs joined through a massless node). The damper acts only in contact and never
  pulls the teeth together. Motor side: N² J_rotor q̈_m = τ_motor − τ_t + τ_friction(q̇_m).
  Link side: M q̈ + c = τ_t + Jᵀ f − b_link q̇.
- Friction on the motor (gear) side: τ_friction = −b q̇ − τ_c tanh(q̇ / ω_s) (smoothed Coulomb,
  zero by default; smoothed friction cannot hold a static load, so it shows as hysteresis in
  motion, not as stiction).
- External endpoint force ``f_ext_n`` (base frame, on the arm), mapped through Jᵀ; in pinned
  mode the rig's stiff pin adds f_pin = −k_pin (p − p_pin) − c_pin (ṗ − ṗ_pin).

Force sign: ``PlantState.f_endpoint_n`` is the force the environment applies **on** the arm.
The force the arm applies to the environment (what a sensor between them measures, and what
STIFFNESS.md writes as F = −K(p − p0)) is its negative; see :mod:`hardware.sim.ft_sensor`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.arm.geometry import DEFAULT_GEOMETRY, ArmGeometry
from hardware.arm.kinematics import forward_kinematics

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]
Integrator = Literal["rk4", "semi_implicit_euler"]
TorqueFn = Callable[[float, FloatArray, FloatArray], ArrayLike]
"""A torque law ``tau_nm = f(time_s, q_motor_rad, qd_motor_rad_per_s)``: shapes (2,), N·m.

Evaluated once per integration sub-step (zero-order hold across the sub-step's stages)."""
MotorTorqueLaw = Callable[[float, float, float, float], tuple[float, float]]
"""The hot path's torque law ``(tau1_nm, tau2_nm) = f(q1_rad, q2_rad, qd1, qd2)``, qd in rad/s.

Motor side (gear output, what the encoders see), plain floats in and out; see
:meth:`ArmPlant.advance`."""
MotorPair = tuple[float, float, float, float]
"""Motor-side state as plain floats: (q1_rad, q2_rad, qd1_rad_per_s, qd2_rad_per_s)."""


class PlantError(RuntimeError):
    """Base class of the simulator plant's run-time errors."""


class SettleTimeoutError(PlantError):
    """The plant did not come to rest within the allowed simulated time."""


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Physical parameters of the arm plant, all SI. Per-joint pairs are (joint 1, joint 2).

    The mass properties are **estimates** for an aluminium arm of this size (a 25 × 6 mm bar per
    link with bearing housings, a light handle), not measurements; replace them with CAD or
    identification values. Inertias are about each body's own centre of mass unless noted.

    Attributes:
        geometry: link lengths and four-bar input-link length (``input_link_m``).
        link1_mass_kg: 0.45 kg, link 1 including the elbow bearing housing.
        link1_com_m: 0.16 m, shoulder axis to link 1's centre of mass, along link 1.
        link1_inertia_kg_m2: 3.0e-3 kg·m² about link 1's centre of mass.
        link2_mass_kg: 0.30 kg, link 2 including its rear four-bar extension.
        link2_com_m: 0.11 m, elbow to link 2's centre of mass, along link 2 towards the endpoint.
        link2_inertia_kg_m2: 1.6e-3 kg·m² about link 2's centre of mass.
        endpoint_mass_kg: 0.10 kg, handle and pin bearing, a point mass at the endpoint.
        coupler_mass_kg: 0.06 kg, four-bar coupler (parallel to link 1), centre at its middle.
        coupler_inertia_kg_m2: 3.8e-4 kg·m² about the coupler's centre (≈ m l1² / 12).
        crank_inertia_kg_m2: 2.0e-5 kg·m², four-bar input link about the motor axis.
        rotor_inertia_kg_m2: 5.0e-5 kg·m² per AK70-10 rotor (estimate), motor side of the gear.
        gear_ratio: 10.0 (AK70-10); the reflected rotor inertia is gear_ratio² × rotor inertia.
        viscous_nm_s_per_rad: motor/gear-side viscous friction, N·m·s/rad; default 0.
        coulomb_nm: motor/gear-side Coulomb friction, N·m; default 0.
        coulomb_smoothing_rad_per_s: velocity scale ω_s of the tanh-smoothed Coulomb term.
        link_viscous_nm_s_per_rad: link-side (joint bearing) viscous friction; default 0.
        backlash_rad: total dead-band width of each gear, output side, rad; default 0.
        gear_stiffness_nm_per_rad: gear-mesh contact stiffness used by the elastic
            transmission, 5e3 N·m/rad (estimate); ignored with a rigid transmission.
        link_stiffness_nm_per_rad: torsional stiffness of each joint's structure in series with
            the gear (the paper's structural flexibility); ``math.inf`` = rigid (default).
        transmission_damping_nm_s_per_rad: damper across each elastic transmission.
        pin_stiffness_n_per_m: stiffness of the validation rig's pin joint, 2e5 N/m.
        pin_damping_n_s_per_m: damping of the rig's pin joint, 200 N·s/m.
        substep_s: fixed integration sub-step, 1e-4 s (10 kHz).
        integrator: ``"rk4"`` (default) or ``"semi_implicit_euler"``.
    """

    geometry: ArmGeometry = DEFAULT_GEOMETRY
    link1_mass_kg: float = 0.45
    link1_com_m: float = 0.16
    link1_inertia_kg_m2: float = 3.0e-3
    link2_mass_kg: float = 0.30
    link2_com_m: float = 0.11
    link2_inertia_kg_m2: float = 1.6e-3
    endpoint_mass_kg: float = 0.10
    coupler_mass_kg: float = 0.06
    coupler_inertia_kg_m2: float = 3.8e-4
    crank_inertia_kg_m2: float = 2.0e-5
    rotor_inertia_kg_m2: Pair = (5.0e-5, 5.0e-5)
    gear_ratio: float = 10.0
    viscous_nm_s_per_rad: Pair = (0.0, 0.0)
    coulomb_nm: Pair = (0.0, 0.0)
    coulomb_smoothing_rad_per_s: float = 0.01
    link_viscous_nm_s_per_rad: Pair = (0.0, 0.0)
    backlash_rad: Pair = (0.0, 0.0)
    gear_stiffness_nm_per_rad: Pair = (5.0e3, 5.0e3)
    link_stiffness_nm_per_rad: Pair = (math.inf, math.inf)
    transmission_damping_nm_s_per_rad: Pair = (1.0, 1.0)
    pin_stiffness_n_per_m: float = 2.0e5
    pin_damping_n_s_per_m: float = 200.0
    substep_s: float = 1.0e-4
    integrator: Integrator = "rk4"

    def __post_init__(self) -> None:  # noqa: C901 - one flat check per field
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("geometry", "integrator"):
                continue
            is_pair = f.type == "Pair"  # annotations are strings (from __future__)
            values = value if isinstance(value, tuple) else (value,)
            if len(values) != (2 if is_pair else 1):
                raise ValueError(f"{f.name} must be a {'pair' if is_pair else 'float'}: {value!r}")
            for v in values:
                if not isinstance(v, int | float) or math.isnan(v) or v < 0.0:
                    raise ValueError(f"{f.name} must be non-negative and not NaN, got {value!r}")
                if math.isinf(v) and not f.name.endswith("stiffness_nm_per_rad"):
                    raise ValueError(f"{f.name} must be finite, got {value!r}")
        positive = ("gear_ratio", "coulomb_smoothing_rad_per_s", "substep_s")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if min(self.rotor_inertia_kg_m2) <= 0.0:
            raise ValueError("rotor_inertia_kg_m2 must be positive (the motor side has mass)")
        if min(self.gear_stiffness_nm_per_rad) <= 0.0 or min(self.link_stiffness_nm_per_rad) <= 0:
            raise ValueError("transmission stiffnesses must be positive (math.inf = rigid)")
        if self.integrator not in ("rk4", "semi_implicit_euler"):
            raise ValueError(
                f"integrator must be 'rk4' or 'semi_implicit_euler', not {self.integrator}"
            )
        if not self.rigid_transmission and not all(
            math.isfinite(k) for k in self.transmission_stiffness_nm_per_rad
        ):
            raise ValueError("an elastic transmission needs a finite gear or link stiffness")

    @property
    def rigid_transmission(self) -> bool:
        """True when motor and link share one state (no backlash, rigid links)."""
        return max(self.backlash_rad) == 0.0 and all(
            math.isinf(k) for k in self.link_stiffness_nm_per_rad
        )

    @property
    def transmission_stiffness_nm_per_rad(self) -> Pair:
        """Series stiffness of gear mesh and link per joint, N·m/rad (elastic transmission)."""
        out = [
            1.0 / (1.0 / kg + 1.0 / kl) if math.isfinite(min(kg, kl)) else min(kg, kl)
            for kg, kl in zip(
                self.gear_stiffness_nm_per_rad, self.link_stiffness_nm_per_rad, strict=True
            )
        ]
        return (out[0], out[1])

    @property
    def reflected_rotor_inertia_kg_m2(self) -> Pair:
        """Rotor inertia seen at the gear output, gear_ratio² · J_rotor, kg·m², per joint."""
        n2 = self.gear_ratio**2
        return (n2 * self.rotor_inertia_kg_m2[0], n2 * self.rotor_inertia_kg_m2[1])


@dataclass(frozen=True, slots=True)
class InertiaConstants:
    """The four numbers of the mass matrix (see the module docstring), link side, SI.

    Attributes:
        a1_kg_m2: M11 without rotor, kg·m².
        a2_kg_m2: M22 without rotor, kg·m².
        hs_kg_m2: coefficient of sin(theta1 − theta2) in M12, kg·m².
        hc_kg_m2: coefficient of cos(theta1 − theta2) in M12, kg·m².
    """

    a1_kg_m2: float
    a2_kg_m2: float
    hs_kg_m2: float
    hc_kg_m2: float

    @classmethod
    def from_params(cls, p: PlantParams) -> InertiaConstants:
        """Collect the body masses of ``p`` into the mass-matrix coefficients."""
        g = p.geometry
        l1, l2, a = g.l1_m, g.l2_m, g.input_link_m
        m2, me, mc = p.link2_mass_kg, p.endpoint_mass_kg, p.coupler_mass_kg
        lc2 = p.link2_com_m
        a1 = (
            p.link1_inertia_kg_m2
            + p.link1_mass_kg * p.link1_com_m**2
            + (m2 + me) * l1**2
            + mc * l1**2 / 4.0
            + p.coupler_inertia_kg_m2
        )
        a2 = p.link2_inertia_kg_m2 + m2 * lc2**2 + me * l2**2 + mc * a**2 + p.crank_inertia_kg_m2
        coupler = mc * a * 0.5 * l1
        hs = (m2 * lc2 + me * l2) * l1 - coupler * math.cos(g.fourbar_offset_rad)
        hc = coupler * math.sin(g.fourbar_offset_rad)
        return cls(a1, a2, hs, hc)


def mass_matrix(
    params: PlantParams, q_rad: ArrayLike, *, include_rotors: bool = True
) -> FloatArray:
    """Joint-space mass matrix M(q) in absolute joint angles.

    Args:
        params: the plant.
        q_rad: joint angles (theta1, theta2), shape (..., 2), rad.
        include_rotors: add the reflected rotor inertias to the diagonal (the inertia a rigid
            arm presents to its motors); False gives the link side alone.

    Returns:
        Shape (..., 2, 2), kg·m², symmetric positive definite.
    """
    q = np.asarray(q_rad, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 2:
        raise ValueError(f"q_rad must have shape (..., 2), got {q.shape}")
    c = InertiaConstants.from_params(params)
    d = q[..., 0] - q[..., 1]
    h = c.hs_kg_m2 * np.sin(d) + c.hc_kg_m2 * np.cos(d)
    jr = params.reflected_rotor_inertia_kg_m2 if include_rotors else (0.0, 0.0)
    out = np.empty((*q.shape[:-1], 2, 2))
    out[..., 0, 0] = c.a1_kg_m2 + jr[0]
    out[..., 1, 1] = c.a2_kg_m2 + jr[1]
    out[..., 0, 1] = h
    out[..., 1, 0] = h
    return out


def coriolis_nm(params: PlantParams, q_rad: ArrayLike, qd_rad_per_s: ArrayLike) -> FloatArray:
    """Centrifugal torque c(q, q̇) = (−h' θ̇2², h' θ̇1²) with M q̈ + c = τ, shape (..., 2), N·m."""
    q = np.asarray(q_rad, dtype=np.float64)
    qd = np.asarray(qd_rad_per_s, dtype=np.float64)
    c = InertiaConstants.from_params(params)
    d = q[..., 0] - q[..., 1]
    hp = c.hs_kg_m2 * np.cos(d) - c.hc_kg_m2 * np.sin(d)
    return np.stack((-hp * qd[..., 1] ** 2, hp * qd[..., 0] ** 2), axis=-1)


def _frozen(values: ArrayLike) -> FloatArray:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class PlantState:
    """A snapshot of the plant; arrays are read-only, base frame, SI.

    Attributes:
        time_s: simulated time, s.
        q_rad: link-side joint angles (theta1, theta2), shape (2,), rad.
        qd_rad_per_s: link-side joint velocities, shape (2,), rad/s.
        q_motor_rad: motor output-shaft angles (what the encoders report), shape (2,), rad;
            equal to ``q_rad`` with a rigid transmission.
        qd_motor_rad_per_s: motor output-shaft velocities, shape (2,), rad/s.
        p_m: endpoint position (x, y), shape (2,), m.
        v_m_per_s: endpoint velocity, shape (2,), m/s.
        f_endpoint_n: total force the environment applies on the arm's endpoint (external
            force plus pin force), shape (2,), N.
        f_constraint_n: the rig pin's part of ``f_endpoint_n`` (zeros when not pinned), N.
    """

    time_s: float
    q_rad: FloatArray
    qd_rad_per_s: FloatArray
    q_motor_rad: FloatArray
    qd_motor_rad_per_s: FloatArray
    p_m: FloatArray
    v_m_per_s: FloatArray
    f_endpoint_n: FloatArray
    f_constraint_n: FloatArray = field(default_factory=lambda: _frozen((0.0, 0.0)))


def _as_vec2(values: ArrayLike, name: str) -> Pair:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]))


_Pin = tuple[float, float, float, float]


class ArmPlant:
    """The simulated arm: link side, optional elastic/backlashed transmission, rig pin.

    Deterministic: the same calls give the same states. Not thread-safe; one owner steps it.

    Example:
        >>> plant = ArmPlant()
        >>> state = plant.step([0.1, 0.0], 0.01)
        >>> bool(state.qd_rad_per_s[0] > 0.0)
        True
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        q_rad: ArrayLike = (0.0, 0.0),
        qd_rad_per_s: ArrayLike = (0.0, 0.0),
    ) -> None:
        self._p = PlantParams() if params is None else params
        self._c = InertiaConstants.from_params(self._p)
        self._rigid = self._p.rigid_transmission
        self._k_t = self._p.transmission_stiffness_nm_per_rad
        self._half_b = (0.5 * self._p.backlash_rad[0], 0.5 * self._p.backlash_rad[1])
        self._f_ext: Pair = (0.0, 0.0)
        self._pin: _Pin | None = None
        self._x: list[float] = []
        self._t = 0.0
        self.reset(q_rad, qd_rad_per_s)

    # ----------------------------------------------------------------------------- set-up
    @property
    def params(self) -> PlantParams:
        """The plant's parameters."""
        return self._p

    @property
    def time_s(self) -> float:
        """Simulated time, s."""
        return self._t

    @property
    def pinned(self) -> bool:
        """True while the endpoint is held by the rig's pin."""
        return self._pin is not None

    def reset(
        self,
        q_rad: ArrayLike,
        qd_rad_per_s: ArrayLike = (0.0, 0.0),
        *,
        q_motor_rad: ArrayLike | None = None,
        qd_motor_rad_per_s: ArrayLike | None = None,
        time_s: float = 0.0,
    ) -> None:
        """Set the state; the motor side defaults to the link side (transmission unloaded).

        Args:
            q_rad: link-side joint angles, shape (2,), rad.
            qd_rad_per_s: link-side joint velocities, shape (2,), rad/s.
            q_motor_rad: motor output-shaft angles (elastic transmission only), rad.
            qd_motor_rad_per_s: motor output-shaft velocities (elastic only), rad/s.
            time_s: simulated time, s.
        """
        q = _as_vec2(q_rad, "q_rad")
        qd = _as_vec2(qd_rad_per_s, "qd_rad_per_s")
        if self._rigid:
            if q_motor_rad is not None or qd_motor_rad_per_s is not None:
                raise ValueError("a rigid transmission has no separate motor state")
            self._x = [*q, *qd]
        else:
            qm = q if q_motor_rad is None else _as_vec2(q_motor_rad, "q_motor_rad")
            qdm = qd if qd_motor_rad_per_s is None else _as_vec2(qd_motor_rad_per_s, "qd_motor")
            self._x = [*q, *qd, *qm, *qdm]
        if not math.isfinite(time_s):
            raise ValueError("time_s must be finite")
        self._t = float(time_s)

    def set_external_force(self, f_ext_n: ArrayLike) -> None:
        """Hold an external force on the endpoint (base frame, on the arm), shape (2,), N."""
        self._f_ext = _as_vec2(f_ext_n, "f_ext_n")

    def pin_endpoint(self, p_m: ArrayLike, *, v_m_per_s: ArrayLike = (0.0, 0.0)) -> None:
        """Hold the endpoint on the rig's stiff pin at ``p_m`` (moving at ``v_m_per_s``).

        The pin is a spring–damper (``pin_stiffness_n_per_m``, ``pin_damping_n_s_per_m``)
        between the endpoint and the pin position, which advances at ``v_m_per_s`` (m/s) from
        now on. Calling it again re-commands the pin (e.g. the next ball-screw stop).
        """
        px, py = _as_vec2(p_m, "p_m")
        vx, vy = _as_vec2(v_m_per_s, "v_m_per_s")
        self._pin = (px, py, vx, vy)

    def release_pin(self) -> None:
        """Free the endpoint from the rig."""
        self._pin = None

    # ------------------------------------------------------------------------- dynamics
    def _friction(self, v: float, i: int) -> float:
        p = self._p
        return -p.viscous_nm_s_per_rad[i] * v - p.coulomb_nm[i] * math.tanh(
            v / p.coulomb_smoothing_rad_per_s
        )

    def _transmission(self, delta: float, ddelta: float, i: int) -> float:
        half = self._half_b[i]
        if delta > half:
            e = delta - half
        elif delta < -half:
            e = delta + half
        else:
            return 0.0
        tau = self._k_t[i] * e + self._p.transmission_damping_nm_s_per_rad[i] * ddelta
        if half > 0.0 and tau * e < 0.0:
            return 0.0  # separating teeth: the damper must not pull them together
        return tau

    def _pin_force(self, x: Sequence[float], pin: _Pin | None) -> Pair:
        if pin is None:
            return (0.0, 0.0)
        g = self._p.geometry
        l1, l2 = g.l1_m, g.l2_m
        s1, c1, s2, c2 = math.sin(x[0]), math.cos(x[0]), math.sin(x[1]), math.cos(x[1])
        px = l1 * c1 - l2 * s2
        py = l1 * s1 + l2 * c2
        vx = -l1 * s1 * x[2] - l2 * c2 * x[3]
        vy = l1 * c1 * x[2] - l2 * s2 * x[3]
        k, c = self._p.pin_stiffness_n_per_m, self._p.pin_damping_n_s_per_m
        return (-k * (px - pin[0]) - c * (vx - pin[2]), -k * (py - pin[1]) - c * (vy - pin[3]))

    def _derivative(self, x: list[float], tau: Pair, pin: _Pin | None) -> list[float]:
        p, ic = self._p, self._c
        l1, l2 = p.geometry.l1_m, p.geometry.l2_m
        q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
        fpx, fpy = self._pin_force(x, pin)
        fx, fy = self._f_ext[0] + fpx, self._f_ext[1] + fpy
        # tau_ext = J^T f with J = [[-l1 s1, -l2 c2], [l1 c1, -l2 s2]]
        r1 = l1 * (-math.sin(q1) * fx + math.cos(q1) * fy) - p.link_viscous_nm_s_per_rad[0] * v1
        r2 = -l2 * (math.cos(q2) * fx + math.sin(q2) * fy) - p.link_viscous_nm_s_per_rad[1] * v2
        d = q1 - q2
        sd, cd = math.sin(d), math.cos(d)
        h = ic.hs_kg_m2 * sd + ic.hc_kg_m2 * cd
        hp = ic.hs_kg_m2 * cd - ic.hc_kg_m2 * sd
        r1 += hp * v2 * v2  # minus the centrifugal term c = (-h' v2^2, h' v1^2)
        r2 -= hp * v1 * v1
        jr = p.reflected_rotor_inertia_kg_m2
        if self._rigid:
            r1 += tau[0] + self._friction(v1, 0)
            r2 += tau[1] + self._friction(v2, 1)
            m11, m22 = ic.a1_kg_m2 + jr[0], ic.a2_kg_m2 + jr[1]
            det = m11 * m22 - h * h
            return [v1, v2, (m22 * r1 - h * r2) / det, (m11 * r2 - h * r1) / det]
        qm1, qm2, w1, w2 = x[4], x[5], x[6], x[7]
        t1 = self._transmission(qm1 - q1, w1 - v1, 0)
        t2 = self._transmission(qm2 - q2, w2 - v2, 1)
        r1 += t1
        r2 += t2
        m11, m22 = ic.a1_kg_m2, ic.a2_kg_m2
        det = m11 * m22 - h * h
        return [
            v1,
            v2,
            (m22 * r1 - h * r2) / det,
            (m11 * r2 - h * r1) / det,
            w1,
            w2,
            (tau[0] - t1 + self._friction(w1, 0)) / jr[0],
            (tau[1] - t2 + self._friction(w2, 1)) / jr[1],
        ]

    @staticmethod
    def _pin_at(pin: _Pin | None, dt_s: float) -> _Pin | None:
        if pin is None:
            return None
        return (pin[0] + pin[2] * dt_s, pin[1] + pin[3] * dt_s, pin[2], pin[3])

    def _advance(self, x: list[float], tau: Pair, h: float) -> list[float]:
        pin = self._pin
        if self._p.integrator == "semi_implicit_euler":
            dx = self._derivative(x, tau, pin)
            out = list(x)
            for pos in range(0, len(x), 4):
                for j in (pos + 2, pos + 3):
                    out[j] = x[j] + h * dx[j]
                    out[j - 2] = x[j - 2] + h * out[j]
            return out
        half = 0.5 * h
        pin_mid = self._pin_at(pin, half)
        k1 = self._derivative(x, tau, pin)
        k2 = self._derivative([a + half * b for a, b in zip(x, k1, strict=True)], tau, pin_mid)
        k3 = self._derivative([a + half * b for a, b in zip(x, k2, strict=True)], tau, pin_mid)
        k4 = self._derivative(
            [a + h * b for a, b in zip(x, k3, strict=True)], tau, self._pin_at(pin, h)
        )
        sixth = h / 6.0
        return [
            a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
        ]

    def step(
        self, tau_nm: ArrayLike | TorqueFn, dt_s: float, *, f_ext_n: ArrayLike | None = None
    ) -> PlantState:
        """Advance by ``dt_s`` with fixed sub-steps of at most ``params.substep_s``.

        Args:
            tau_nm: motor output-shaft torques, shape (2,), N·m, held over the step; or a
                :data:`TorqueFn` evaluated at the start of every sub-step from the motor state.
            dt_s: duration, s (> 0); split into ceil(dt_s / substep_s) equal sub-steps.
            f_ext_n: if given, replaces the held external endpoint force (base frame, on the
                arm, shape (2,), N) from now on, as :meth:`set_external_force`.

        Returns:
            The state at the end of the step.
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
        if f_ext_n is not None:
            self.set_external_force(f_ext_n)
        law: TorqueFn | None = None
        tau = (0.0, 0.0)
        if callable(tau_nm):
            law = tau_nm
        else:
            tau = _as_vec2(tau_nm, "tau_nm")
        n = max(1, math.ceil(dt_s / self._p.substep_s - 1e-9))
        h = dt_s / n
        t0 = self._t
        for i in range(n):
            if law is not None:
                qm, qdm = self.motor_state()
                tau = _as_vec2(law(self._t, qm, qdm), "torque law output")
            self._x = self._advance(self._x, tau, h)
            self._pin = self._pin_at(self._pin, h)
            self._t = t0 + (i + 1) * h
        if not all(math.isfinite(v) for v in self._x):
            raise PlantError("the plant state diverged (sub-step too long for the stiffnesses?)")
        return self.state

    # ------------------------------------------------------------------------- hot path
    def advance(self, law: MotorTorqueLaw, *, steps: int, dt_s: float) -> MotorPair:
        """Hot path: ``steps`` steps of ``dt_s``, each under the torque ``law`` gives at its start.

        The same arithmetic, bit for bit, as ``steps`` calls of :meth:`step` with the constant
        torque ``law(*motor state)``, without the per-call checks, arrays and
        :class:`PlantState`: a rigid transmission with the RK4 integrator runs a dedicated
        plain-float kernel; other parameters run the reference integrator per sub-step.

        Args:
            law: motor torques from the motor state, see :data:`MotorTorqueLaw`; called once
                per step, before the step. Its output is not checked (a non-finite torque shows
                as divergence).
            steps: number of steps (≥ 0).
            dt_s: duration of each step, s (> 0); split as by :meth:`step`.

        Returns:
            The motor state after the last step, see :data:`MotorPair`.

        Raises:
            PlantError: the state diverged; the plant is left at (or just before) that step.
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
        if steps < 0:
            raise ValueError(f"steps must be non-negative, got {steps}")
        m = max(1, math.ceil(dt_s / self._p.substep_s - 1e-9))
        if self._rigid and self._p.integrator == "rk4":
            self._advance_rigid_rk4(law, steps, dt_s / m, m)
        else:
            self._advance_reference(law, steps, dt_s / m, m)
        x = self._x
        return (x[0], x[1], x[2], x[3]) if self._rigid else (x[4], x[5], x[6], x[7])

    def _advance_reference(self, law: MotorTorqueLaw, steps: int, h: float, m: int) -> None:
        """:meth:`advance` through the reference :meth:`_advance` (any transmission)."""
        motor = 0 if self._rigid else 4
        for _ in range(steps):
            x = self._x
            tau = law(x[motor], x[motor + 1], x[motor + 2], x[motor + 3])
            t0 = self._t
            try:
                for i in range(m):
                    self._x = self._advance(self._x, tau, h)
                    self._pin = self._pin_at(self._pin, h)
                    self._t = t0 + (i + 1) * h
            except ValueError as exc:  # math.sin of an infinite angle, mid-step
                raise PlantError("the plant state diverged") from exc
            if not all(math.isfinite(v) for v in self._x):
                raise PlantError("the plant state diverged (sub-step too long?)")

    def _advance_rigid_rk4(self, law: MotorTorqueLaw, steps: int, h: float, m: int) -> None:
        """:meth:`advance` for a rigid transmission and RK4, in local floats.

        Mirrors :meth:`_derivative` and :meth:`_advance` operation by operation (the same
        rounding, hence the same trajectory); ``tests/hardware/test_sim_fast_path.py`` holds
        it to that. Without endpoint force, pin or Coulomb friction it runs
        :meth:`_advance_free_rk4`.
        """
        p, ic = self._p, self._c
        jr = p.reflected_rotor_inertia_kg_m2
        m11, m22 = ic.a1_kg_m2 + jr[0], ic.a2_kg_m2 + jr[1]
        m11_m22 = m11 * m22
        hs, hc = ic.hs_kg_m2, ic.hc_kg_m2
        b1, b2 = p.viscous_nm_s_per_rad
        lb1, lb2 = p.link_viscous_nm_s_per_rad
        sin, cos = math.sin, math.cos
        pin = self._pin
        if pin is None and self._f_ext == (0.0, 0.0) and max(p.coulomb_nm) == 0.0:
            self._advance_free_rk4(law, steps, h, m)
            return
        l1, l2 = p.geometry.l1_m, p.geometry.l2_m
        fe1, fe2 = self._f_ext
        k_pin, c_pin = p.pin_stiffness_n_per_m, p.pin_damping_n_s_per_m
        pvx, pvy = (0.0, 0.0) if pin is None else (pin[2], pin[3])
        c1, c2 = p.coulomb_nm
        ws = p.coulomb_smoothing_rad_per_s
        tanh = math.tanh

        def rhs(
            q1: float, q2: float, v1: float, v2: float, u1: float, u2: float, px: float, py: float
        ) -> tuple[float, float]:
            s1, co1, s2, co2 = sin(q1), cos(q1), sin(q2), cos(q2)
            fx, fy = fe1, fe2
            if pin is not None:
                ex = l1 * co1 - l2 * s2
                ey = l1 * s1 + l2 * co2
                evx = -l1 * s1 * v1 - l2 * co2 * v2
                evy = l1 * co1 * v1 - l2 * s2 * v2
                fx = fe1 + (-k_pin * (ex - px) - c_pin * (evx - pvx))
                fy = fe2 + (-k_pin * (ey - py) - c_pin * (evy - pvy))
            r1 = l1 * (-s1 * fx + co1 * fy) - lb1 * v1
            r2 = -l2 * (co2 * fx + s2 * fy) - lb2 * v2
            d = q1 - q2
            sd, cd = sin(d), cos(d)
            hh = hs * sd + hc * cd
            hp = hs * cd - hc * sd
            r1 += hp * v2 * v2
            r2 -= hp * v1 * v1
            r1 += u1 + (-b1 * v1 - c1 * tanh(v1 / ws))
            r2 += u2 + (-b2 * v2 - c2 * tanh(v2 / ws))
            det = m11_m22 - hh * hh
            return (m22 * r1 - hh * r2) / det, (m11 * r2 - hh * r1) / det

        half, sixth = 0.5 * h, h / 6.0
        q1, q2, v1, v2 = self._x
        px, py = (0.0, 0.0) if pin is None else (pin[0], pin[1])
        t = self._t
        try:
            for _ in range(steps):
                u1, u2 = law(q1, q2, v1, v2)
                t0 = t
                try:
                    for i in range(m):
                        # k_i = (position rates, velocity rates) of RK4's four stages
                        a1, a2 = rhs(q1, q2, v1, v2, u1, u2, px, py)
                        mx, my = px + pvx * half, py + pvy * half
                        w1, w2 = v1 + half * a1, v2 + half * a2
                        b1_, b2_ = rhs(q1 + half * v1, q2 + half * v2, w1, w2, u1, u2, mx, my)
                        y1, y2 = v1 + half * b1_, v2 + half * b2_
                        g1, g2 = rhs(q1 + half * w1, q2 + half * w2, y1, y2, u1, u2, mx, my)
                        px, py = px + pvx * h, py + pvy * h
                        z1, z2 = v1 + h * g1, v2 + h * g2
                        e1, e2 = rhs(q1 + h * y1, q2 + h * y2, z1, z2, u1, u2, px, py)
                        q1 = q1 + sixth * (v1 + 2.0 * w1 + 2.0 * y1 + z1)
                        q2 = q2 + sixth * (v2 + 2.0 * w2 + 2.0 * y2 + z2)
                        v1 = v1 + sixth * (a1 + 2.0 * b1_ + 2.0 * g1 + e1)
                        v2 = v2 + sixth * (a2 + 2.0 * b2_ + 2.0 * g2 + e2)
                        t = t0 + (i + 1) * h
                except ValueError as exc:  # math.sin of an infinite angle, mid-step
                    raise PlantError("the plant state diverged") from exc
                s = q1 + q2 + v1 + v2
                if s - s != 0.0:  # inf or NaN somewhere
                    raise PlantError("the plant state diverged (sub-step too long?)")
        finally:
            self._x = [q1, q2, v1, v2]
            self._t = t
            if pin is not None:
                self._pin = (px, py, pvx, pvy)

    def _advance_free_rk4(self, law: MotorTorqueLaw, steps: int, h: float, m: int) -> None:
        """:meth:`_advance_rigid_rk4` without endpoint force, pin or Coulomb friction (the
        simulated arm's usual case), the right-hand side written out in each RK4 stage.

        ``J^T f = 0`` and friction is ``-b v`` exactly, so each stage is :meth:`_derivative`'s
        arithmetic without those terms, operation by operation (the same rounding, hence the
        same trajectory; ``tests/hardware/test_sim_fast_path.py``), and no call per stage.
        """
        p, ic = self._p, self._c
        jr = p.reflected_rotor_inertia_kg_m2
        m11, m22 = ic.a1_kg_m2 + jr[0], ic.a2_kg_m2 + jr[1]
        m11_m22 = m11 * m22
        hs, hc = ic.hs_kg_m2, ic.hc_kg_m2
        b1, b2 = p.viscous_nm_s_per_rad
        lb1, lb2 = p.link_viscous_nm_s_per_rad
        nlb1, nlb2 = -lb1, -lb2  # -lb * v is (-lb) * v
        sin, cos = math.sin, math.cos
        half, sixth = 0.5 * h, h / 6.0
        q1, q2, v1, v2 = self._x
        t = self._t
        try:
            for _ in range(steps):
                u1, u2 = law(q1, q2, v1, v2)
                t0 = t
                try:
                    for i in range(m):
                        # stage 1 at (q, v)
                        d = q1 - q2
                        sd, cd = sin(d), cos(d)
                        hh = hs * sd + hc * cd
                        hp = hs * cd - hc * sd
                        r1 = (nlb1 * v1 + hp * v2 * v2) + (u1 - b1 * v1)
                        r2 = (nlb2 * v2 - hp * v1 * v1) + (u2 - b2 * v2)
                        det = m11_m22 - hh * hh
                        a1, a2 = (m22 * r1 - hh * r2) / det, (m11 * r2 - hh * r1) / det
                        # stage 2 at (q + h/2 v, w)
                        w1, w2 = v1 + half * a1, v2 + half * a2
                        d = (q1 + half * v1) - (q2 + half * v2)
                        sd, cd = sin(d), cos(d)
                        hh = hs * sd + hc * cd
                        hp = hs * cd - hc * sd
                        r1 = (nlb1 * w1 + hp * w2 * w2) + (u1 - b1 * w1)
                        r2 = (nlb2 * w2 - hp * w1 * w1) + (u2 - b2 * w2)
                        det = m11_m22 - hh * hh
                        c1, c2 = (m22 * r1 - hh * r2) / det, (m11 * r2 - hh * r1) / det
                        # stage 3 at (q + h/2 w, y)
                        y1, y2 = v1 + half * c1, v2 + half * c2
                        d = (q1 + half * w1) - (q2 + half * w2)
                        sd, cd = sin(d), cos(d)
                        hh = hs * sd + hc * cd
                        hp = hs * cd - hc * sd
                        r1 = (nlb1 * y1 + hp * y2 * y2) + (u1 - b1 * y1)
                        r2 = (nlb2 * y2 - hp * y1 * y1) + (u2 - b2 * y2)
                        det = m11_m22 - hh * hh
                        g1, g2 = (m22 * r1 - hh * r2) / det, (m11 * r2 - hh * r1) / det
                        # stage 4 at (q + h y, z)
                        z1, z2 = v1 + h * g1, v2 + h * g2
                        d = (q1 + h * y1) - (q2 + h * y2)
                        sd, cd = sin(d), cos(d)
                        hh = hs * sd + hc * cd
                        hp = hs * cd - hc * sd
                        r1 = (nlb1 * z1 + hp * z2 * z2) + (u1 - b1 * z1)
                        r2 = (nlb2 * z2 - hp * z1 * z1) + (u2 - b2 * z2)
                        det = m11_m22 - hh * hh
                        e1, e2 = (m22 * r1 - hh * r2) / det, (m11 * r2 - hh * r1) / det
                        q1 = q1 + sixth * (v1 + 2.0 * w1 + 2.0 * y1 + z1)
                        q2 = q2 + sixth * (v2 + 2.0 * w2 + 2.0 * y2 + z2)
                        v1 = v1 + sixth * (a1 + 2.0 * c1 + 2.0 * g1 + e1)
                        v2 = v2 + sixth * (a2 + 2.0 * c2 + 2.0 * g2 + e2)
                        t = t0 + (i + 1) * h
                except ValueError as exc:  # math.sin of an infinite angle, mid-step
                    raise PlantError("the plant state diverged") from exc
                s = q1 + q2 + v1 + v2
                if s - s != 0.0:  # inf or NaN somewhere
                    raise PlantError("the plant state diverged (sub-step too long?)")
        finally:
            self._x = [q1, q2, v1, v2]
            self._t = t

    # ---------------------------------------------------------------------------- readout
    def motor_state(self) -> tuple[FloatArray, FloatArray]:
        """What the encoders see: (q_motor_rad, qd_motor_rad_per_s), shapes (2,), gear output."""
        x = self._x
        if self._rigid:
            return np.array(x[0:2]), np.array(x[2:4])
        return np.array(x[4:6]), np.array(x[6:8])

    @property
    def state(self) -> PlantState:
        """The current state as a frozen snapshot."""
        x = self._x
        g = self._p.geometry
        s1, c1, s2, c2 = math.sin(x[0]), math.cos(x[0]), math.sin(x[1]), math.cos(x[1])
        f_pin = self._pin_force(x, self._pin)
        motor = x[0:4] if self._rigid else x[4:8]
        # One read-only buffer, viewed per field: a snapshot costs one array, not eight.
        buf = np.array(
            (
                *x[0:4],
                *motor,
                g.l1_m * c1 - g.l2_m * s2,
                g.l1_m * s1 + g.l2_m * c2,
                -g.l1_m * s1 * x[2] - g.l2_m * c2 * x[3],
                g.l1_m * c1 * x[2] - g.l2_m * s2 * x[3],
                self._f_ext[0] + f_pin[0],
                self._f_ext[1] + f_pin[1],
                *f_pin,
            ),
            dtype=np.float64,
        )
        buf.flags.writeable = False
        return PlantState(
            time_s=self._t,
            q_rad=buf[0:2],
            qd_rad_per_s=buf[2:4],
            q_motor_rad=buf[4:6],
            qd_motor_rad_per_s=buf[6:8],
            p_m=buf[8:10],
            v_m_per_s=buf[10:12],
            f_endpoint_n=buf[12:14],
            f_constraint_n=buf[14:16],
        )

    def endpoint_force_n(self) -> Pair:
        """``state.f_endpoint_n`` without the snapshot: force on the arm, base frame, N."""
        f_pin = self._pin_force(self._x, self._pin)
        return (self._f_ext[0] + f_pin[0], self._f_ext[1] + f_pin[1])

    def kinetic_energy_j(self) -> float:
        """Kinetic energy of links, four-bar and rotors, J."""
        x = self._x
        q, qd = np.array(x[0:2]), np.array(x[2:4])
        m = mass_matrix(self._p, q, include_rotors=self._rigid)
        ke = 0.5 * float(qd @ m @ qd)
        if not self._rigid:
            jr = self._p.reflected_rotor_inertia_kg_m2
            ke += 0.5 * (jr[0] * x[6] ** 2 + jr[1] * x[7] ** 2)
        return ke

    def elastic_energy_j(self) -> float:
        """Energy stored in the transmission springs and the rig's pin spring, J."""
        x = self._x
        energy = 0.0
        if not self._rigid:
            for i in (0, 1):
                delta, half = x[4 + i] - x[i], self._half_b[i]
                e = max(0.0, abs(delta) - half)
                energy += 0.5 * self._k_t[i] * e * e
        if self._pin is not None:
            p = forward_kinematics(self._p.geometry, np.array(x[0:2]))
            dp = p - np.array(self._pin[0:2])
            energy += 0.5 * self._p.pin_stiffness_n_per_m * float(dp @ dp)
        return energy


def settle(
    plant: ArmPlant,
    tau_fn: TorqueFn,
    *,
    v_tol_rad_per_s: float = 1e-7,
    window_s: float = 0.005,
    max_time_s: float = 30.0,
) -> PlantState:
    """Run ``plant`` in place under ``tau_fn`` until every velocity stays below tolerance.

    Args:
        plant: the plant, stepped in place (its external force and pin stay as set).
        tau_fn: the motor torque law, see :data:`TorqueFn`.
        v_tol_rad_per_s: rest means all link and motor velocities below this at the ends of two
            consecutive windows, rad/s.
        window_s: check interval, s.
        max_time_s: simulated-time budget, s.

    Raises:
        SettleTimeoutError: not at rest within ``max_time_s``.
    """
    t_end = plant.time_s + max_time_s
    calm = 0
    while plant.time_s < t_end:
        state = plant.step(tau_fn, window_s)
        v_max = max(np.max(np.abs(state.qd_rad_per_s)), np.max(np.abs(state.qd_motor_rad_per_s)))
        calm = calm + 1 if v_max < v_tol_rad_per_s else 0
        if calm >= 2:
            return state
    raise SettleTimeoutError(f"plant not at rest after {max_time_s} s of simulated time")


def static_equilibrium(
    params_or_plant: PlantParams | ArmPlant,
    tau_fn: TorqueFn,
    f_ext_n: ArrayLike,
    q_start: ArrayLike,
    *,
    extra_damping_nm_s_per_rad: float = 1.0,
    v_tol_rad_per_s: float = 1e-7,
    max_time_s: float = 30.0,
) -> FloatArray:
    """Where the arm comes to rest under a torque law and a constant endpoint force.

    Integrates a fresh plant (the parameters of ``params_or_plant``, its state and pin ignored)
    from rest at ``q_start`` with ``extra_damping_nm_s_per_rad`` added to the motor- and
    link-side viscous friction, until it stops. Dissipation changes the path, not the rest
    point, except where the rest point is not unique (inside a backlash dead-band), where the
    path from ``q_start`` decides, as on the real arm.

    Args:
        params_or_plant: the plant parameters (or a plant to take them from).
        tau_fn: the motor torque law, e.g. ``lambda t, q, qd: -k * (q - q0)``.
        f_ext_n: constant endpoint force on the arm, base frame, shape (2,), N.
        q_start: initial joint angles, shape (2,), rad.
        extra_damping_nm_s_per_rad: added viscous damping per joint, N·m·s/rad.
        v_tol_rad_per_s: rest tolerance on all velocities, rad/s.
        max_time_s: simulated-time budget, s.

    Returns:
        Link-side joint angles at rest, shape (2,), rad.

    Raises:
        SettleTimeoutError: no rest point reached (e.g. nothing resists the force).
    """
    params = params_or_plant.params if isinstance(params_or_plant, ArmPlant) else params_or_plant
    if not (math.isfinite(extra_damping_nm_s_per_rad) and extra_damping_nm_s_per_rad >= 0.0):
        raise ValueError("extra_damping_nm_s_per_rad must be non-negative and finite")
    b = extra_damping_nm_s_per_rad
    damped = dataclasses.replace(
        params,
        viscous_nm_s_per_rad=(
            params.viscous_nm_s_per_rad[0] + b,
            params.viscous_nm_s_per_rad[1] + b,
        ),
        link_viscous_nm_s_per_rad=(
            params.link_viscous_nm_s_per_rad[0] + b,
            params.link_viscous_nm_s_per_rad[1] + b,
        ),
    )
    plant = ArmPlant(damped, q_rad=q_start)
    plant.set_external_force(f_ext_n)
    state = settle(plant, tau_fn, v_tol_rad_per_s=v_tol_rad_per_s, max_time_s=max_time_s)
    _log.debug("static equilibrium at q = %s rad after %.3f s", state.q_rad, state.time_s)
    return np.array(state.q_rad)
