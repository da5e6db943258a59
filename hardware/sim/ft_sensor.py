"""Simulated six-axis force/torque sensor at the arm's endpoint (layer: hardware, simulator).

Models the validation rig's ATI Gamma: the endpoint is joined to the sensor through a vertical
pin bearing, which passes planar forces and no moments. The sensor therefore reads the planar
interaction force, Fz ≈ 0 and torques ≈ 0 (exactly the moment of the planar force about the
sensor origin if the pin sits ``pin_height_m`` above it), plus a constant bias and Gaussian
noise from a seeded ``numpy.random.Generator``.

Sign: the sensor measures the force the **arm applies to the sensor**, i.e. the negative of the
force on the arm (``PlantState.f_endpoint_n``). For a rendered spring this is STIFFNESS.md's
F = −K (p − p0): pushing the endpoint to +X reads negative Fx.

Frame: the sensor frame's z is the base frame's z (up); its x axis is the base X rotated by
``mount_yaw_rad`` about z.

    >>> import numpy as np
    >>> sensor = FtSensor(FtSensorParams(force_noise_std_n=(0.0, 0.0, 0.0)), seed=1)
    >>> sensor.measure(np.array([2.0, -1.0])).force_n.tolist()
    [-2.0, 1.0, 0.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.sim.plant import PlantState

FloatArray = NDArray[np.float64]
Triple = tuple[float, float, float]
Six = tuple[float, float, float, float, float, float]


def _frozen(values: ArrayLike) -> FloatArray:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class Wrench:
    """One sensor reading in the sensor frame; arrays are read-only.

    Attributes:
        force_n: (Fx, Fy, Fz), shape (3,), N.
        torque_nm: (Tx, Ty, Tz), shape (3,), N·m.
    """

    force_n: FloatArray
    torque_nm: FloatArray


@dataclass(frozen=True, slots=True)
class FtSensorParams:
    """Noise, bias and mounting of the simulated sensor, SI.

    Noise defaults are estimates of the order of an ATI Gamma's resolution, not a datasheet.

    Attributes:
        force_noise_std_n: standard deviation of Gaussian noise on (Fx, Fy, Fz), N.
        torque_noise_std_nm: standard deviation on (Tx, Ty, Tz), N·m.
        force_bias_n: constant offset added to (Fx, Fy, Fz), N.
        torque_bias_nm: constant offset added to (Tx, Ty, Tz), N·m.
        mount_yaw_rad: rotation of the sensor frame about z relative to the base frame, rad.
        pin_height_m: height of the pin's force line above the sensor origin along z, m.
    """

    force_noise_std_n: Triple = (0.02, 0.02, 0.04)
    torque_noise_std_nm: Triple = (5e-4, 5e-4, 5e-4)
    force_bias_n: Triple = (0.0, 0.0, 0.0)
    torque_bias_nm: Triple = (0.0, 0.0, 0.0)
    mount_yaw_rad: float = 0.0
    pin_height_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("force_noise_std_n", "torque_noise_std_nm", "force_bias_n", "torque_bias_nm"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"{name} must be three finite numbers, got {value!r}")
        for name in ("force_noise_std_n", "torque_noise_std_nm"):
            if min(getattr(self, name)) < 0.0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        for name in ("mount_yaw_rad", "pin_height_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")


class FtSensor:
    """A seeded, simulated six-axis F/T sensor. The same seed gives the same readings.

    Args:
        params: noise, bias and mounting; defaults to :class:`FtSensorParams`.
        seed: seed of ``numpy.random.default_rng``; ``None`` draws from the OS (not
            reproducible). Defaults to 0 so simulations are reproducible unless asked otherwise.
    """

    def __init__(self, params: FtSensorParams | None = None, *, seed: int | None = 0) -> None:
        self._p = FtSensorParams() if params is None else params
        self._rng = np.random.default_rng(seed)
        self._cos_yaw = math.cos(self._p.mount_yaw_rad)
        self._sin_yaw = math.sin(self._p.mount_yaw_rad)

    @property
    def params(self) -> FtSensorParams:
        """The sensor's parameters."""
        return self._p

    def ideal(self, force_on_arm_n: ArrayLike) -> Wrench:
        """The noiseless, unbiased reading for a planar force on the arm (base frame, (2,), N)."""
        w = self._ideal(*_planar(force_on_arm_n))
        return Wrench(force_n=_frozen(w[:3]), torque_nm=_frozen(w[3:]))

    def measure(self, force_on_arm_n: ArrayLike) -> Wrench:
        """A noisy, biased reading for a planar force on the arm (base frame, (2,), N)."""
        w = self._measure(*_planar(force_on_arm_n))
        return Wrench(force_n=_frozen(w[:3]), torque_nm=_frozen(w[3:]))

    def measure_planar_n(self, force_on_arm_n: tuple[float, float]) -> tuple[float, float]:
        """``measure(force_on_arm_n).force_n[:2]`` without building the wrench: (Fx, Fy), N.

        The same reading (the same noise draws): calls of either method may be interleaved.
        """
        w = self._measure(*_planar(force_on_arm_n))
        return w[0], w[1]

    def read(self, state: PlantState) -> Wrench:
        """A reading of the plant's endpoint interaction force ``state.f_endpoint_n``."""
        return self.measure(state.f_endpoint_n)

    # Plain floats (a reading a control cycle): numpy on 3-vectors costs more than the numbers.
    def _ideal(self, fx_arm_n: float, fy_arm_n: float) -> Six:
        c, s = self._cos_yaw, self._sin_yaw
        fx_b, fy_b = -fx_arm_n, -fy_arm_n  # force of the arm on the sensor
        fx, fy = c * fx_b + s * fy_b, -s * fx_b + c * fy_b  # base -> sensor frame
        h = self._p.pin_height_m
        # (0, 0, h) x (fx, fy, 0), component by component as numpy.cross computes it
        return (fx, fy, 0.0, 0.0 * 0.0 - h * fy, h * fx - 0.0 * 0.0, 0.0 * fy - 0.0 * fx)

    def _measure(self, fx_arm_n: float, fy_arm_n: float) -> Six:
        clean = self._ideal(fx_arm_n, fy_arm_n)
        p = self._p
        n0, n1, n2, n3, n4, n5 = self._rng.standard_normal(6).tolist()
        fb, fs, tb, ts = (
            p.force_bias_n,
            p.force_noise_std_n,
            p.torque_bias_nm,
            p.torque_noise_std_nm,
        )
        return (
            clean[0] + fb[0] + n0 * fs[0],
            clean[1] + fb[1] + n1 * fs[1],
            clean[2] + fb[2] + n2 * fs[2],
            clean[3] + tb[0] + n3 * ts[0],
            clean[4] + tb[1] + n4 * ts[1],
            clean[5] + tb[2] + n5 * ts[2],
        )


def _planar(force_on_arm_n: ArrayLike) -> tuple[float, float]:
    """A planar force as two finite floats (ValueError otherwise)."""
    f = force_on_arm_n
    if isinstance(f, tuple) and len(f) == 2 and type(f[0]) is float and type(f[1]) is float:
        fx, fy = f
    else:
        arr = np.asarray(f, dtype=np.float64)
        if arr.shape != (2,):
            raise ValueError(f"force_on_arm_n must be finite with shape (2,), got {arr!r}")
        fx, fy = float(arr[0]), float(arr[1])
    if not (math.isfinite(fx) and math.isfinite(fy)):
        raise ValueError(f"force_on_arm_n must be finite with shape (2,), got {f!r}")
    return fx, fy
