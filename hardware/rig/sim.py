"""The simulated validation rig, stepped in simulated time (layer: hardware, simulator).

What runs, per control period, is the real chain: the host's
:class:`hardware.can_driver.MotorBus` encodes MIT commands with the AK70-10 codec (quantised to
the wire's 12/16 bits, clamped to the ranges), python-can's virtual bus carries them, the
firmware twins (:mod:`hardware.sim.firmware_twin`) decode them and render the PD law
τ = Kp(p_des − p) + Kd(v_des − v) + t_ff, saturated to ±25 N·m, at 10 kHz on the arm plant
(:mod:`hardware.sim.plant`), and reply with the encoded state. Nothing runs in a thread and no
wall clock is read: :meth:`SimulatedRig.advance` moves simulated time, so a run is
deterministic and as fast as the CPU allows.

The rig: the plant in pinned mode (``ArmPlant.pin_endpoint``: the stiff pin bearing of the
paper's rig) with the pin carried by a simulated ball-screw carriage
(:class:`SimLinearActuator`, constant-speed moves along the test axis), and the simulated
F/T sensor (:class:`hardware.sim.FtSensor`, seeded) reading the pin's constraint force.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hardware.can_driver import BusConfig, DriverSettings, MotorBus, MotorConfig, open_bus
from hardware.rig.interfaces import ForceTorqueSensor, LinearActuator, RigWrench
from hardware.sim.firmware_twin import (
    FirmwareTwin,
    FirmwareTwinGroup,
    MotorStatePlantAdapter,
    TwinConfig,
)
from hardware.sim.ft_sensor import FtSensor, FtSensorParams
from hardware.sim.plant import ArmPlant, PlantParams

__all__ = ["SimForceTorqueSensor", "SimLinearActuator", "SimRigConfig", "SimulatedRig"]

Pair = tuple[float, float]

_PHYSICS_DT_S = 1e-4


@dataclass(frozen=True, slots=True)
class SimRigConfig:
    """The simulated rig's parameters (SI).

    Attributes:
        plant: the arm plant (its pin stiffness is the rig's pin bearing).
        sensor: F/T sensor noise, bias and mounting.
        sensor_seed: seed of the sensor's noise.
        carriage_speed_m_per_s: ball-screw carriage speed of every move, m/s.
        travel_m: soft travel limit of the carriage about its zero, m.
        motor_ids: CAN IDs of joint 1's and joint 2's motors.
        motor_heating_c_per_nm2_s: the twins' thermal model (°C per (N·m)² per s); ``None``:
            the twin's default; 0 switches motor heating off.
    """

    plant: PlantParams = field(default_factory=PlantParams)
    sensor: FtSensorParams = field(default_factory=FtSensorParams)
    sensor_seed: int = 0
    carriage_speed_m_per_s: float = 0.020
    travel_m: float = 0.040
    motor_ids: tuple[int, int] = (1, 2)
    motor_heating_c_per_nm2_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.carriage_speed_m_per_s) and self.carriage_speed_m_per_s > 0):
            raise ValueError("carriage_speed_m_per_s must be positive")
        if not (math.isfinite(self.travel_m) and self.travel_m > 0):
            raise ValueError("travel_m must be positive")


class _LockstepBus:
    """A python-can bus proxy: after each send the twins handle the frame at simulated time."""

    def __init__(self, bus: Any, answer: Callable[[], object]) -> None:
        self._bus = bus
        self._answer = answer

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout=timeout)
        self._answer()

    def recv(self, timeout: float | None = None) -> Any:
        return self._bus.recv(timeout=timeout)

    @property
    def state(self) -> Any:
        return self._bus.state

    def shutdown(self) -> None:
        self._bus.shutdown()


class SimulatedRig:
    """Plant + firmware twins + host driver + carriage + F/T sensor, in simulated time.

    Use :attr:`driver` exactly as the real :class:`~hardware.can_driver.MotorBus`; after each
    exchange call :meth:`advance` with the control period. :meth:`mount` puts the arm at a
    reference pose with the carriage at zero and the test axis along ``direction``.

    Args:
        config: the rig's parameters.
        q_initial_rad: the plant's initial joint angles, rad.
    """

    def __init__(self, config: SimRigConfig | None = None, *, q_initial_rad: Pair = (0.0, 0.0)):
        self.config = config or SimRigConfig()
        self.plant = ArmPlant(self.config.plant, q_rad=q_initial_rad)
        self._channel = f"rig-sim-{uuid.uuid4().hex[:12]}"
        heating = self.config.motor_heating_c_per_nm2_s
        extra = {} if heating is None else {"heating_c_per_nm2_s": heating}
        twins = [
            FirmwareTwin(TwinConfig(motor_id=i, seed=i, **extra))  # type: ignore[arg-type]
            for i in self.config.motor_ids
        ]
        self.twins = FirmwareTwinGroup(
            twins,
            channel=self._channel,
            plant=MotorStatePlantAdapter(self.plant),
            physics_dt_s=_PHYSICS_DT_S,
        )
        bus = _LockstepBus(
            open_bus(BusConfig(interface="virtual", channel=self._channel)),
            lambda: self.twins.poll(self.time_s),
        )
        # Replies arrive inside send(), so the reply timeout never elapses in a healthy run.
        self.driver = MotorBus(
            bus,  # type: ignore[arg-type]  # duck-typed python-can bus proxy
            [
                MotorConfig(motor_id=i, name=f"joint {n}")
                for n, i in enumerate(self.config.motor_ids, 1)
            ],
            settings=DriverSettings(reply_timeout_s=0.05),
        )
        self.actuator = SimLinearActuator(self)
        self.sensor = SimForceTorqueSensor(self)
        self._mount_p_m: Pair = (0.0, 0.0)
        self._u: Pair = (1.0, 0.0)
        # carriage: position s (m from its zero) moving towards target at constant speed
        self._s_m = 0.0
        self._target_m = 0.0
        self.speed_m_per_s = self.config.carriage_speed_m_per_s
        """Carriage speed of the moves, m/s (set through ``actuator.set_speed``)."""
        self._closed = False

    # ------------------------------------------------------------------ set-up

    @property
    def time_s(self) -> float:
        """Simulated time, s."""
        return self.twins.sim_time_s

    def mount(self, q_rad: Pair, direction: Pair) -> None:
        """Put the arm at rest at ``q_rad`` and pin its endpoint to the carriage, at zero.

        Args:
            q_rad: reference pose, rad.
            direction: the screw's axis in the base frame (normalised here).
        """
        norm = math.hypot(direction[0], direction[1])
        if not norm > 0:
            raise ValueError("the screw direction must be a non-zero vector")
        self._u = (direction[0] / norm, direction[1] / norm)
        self.plant.reset(q_rad, time_s=self.time_s)
        for twin, q in zip(self.twins.twins.values(), q_rad, strict=True):
            twin.state.q_rad, twin.state.qd_rad_per_s, twin.state.tau_nm = float(q), 0.0, 0.0
        p = self.plant.state.p_m
        self._mount_p_m = (float(p[0]), float(p[1]))
        self._s_m = self._target_m = 0.0
        self._pin(0.0)

    def _pin(self, v_m_per_s: float) -> None:
        u, p0 = self._u, self._mount_p_m
        self.plant.pin_endpoint(
            (p0[0] + self._s_m * u[0], p0[1] + self._s_m * u[1]),
            v_m_per_s=(v_m_per_s * u[0], v_m_per_s * u[1]),
        )

    # ------------------------------------------------------------------ time

    def advance(self, duration_s: float) -> None:
        """Advance physics (twins' PD law on the plant, carriage motion) by ``duration_s`` s.

        ``duration_s`` is rounded to whole 0.1 ms physics sub-steps.
        """
        n = round(duration_s / _PHYSICS_DT_S)
        while n > 0:
            gap = self._target_m - self._s_m
            if gap == 0.0:
                self.twins.advance(n * _PHYSICS_DT_S)
                return
            speed = self.speed_m_per_s
            v = math.copysign(speed, gap)
            arrive = max(1, math.ceil(abs(gap) / speed / _PHYSICS_DT_S - 1e-9))
            k = min(n, arrive)
            self._pin(v)
            self.twins.advance(k * _PHYSICS_DT_S)
            if k == arrive:  # arrived (overshooting by less than one sub-step's travel)
                self._s_m = self._target_m
                self._pin(0.0)
            else:
                self._s_m += v * k * _PHYSICS_DT_S
            n -= k

    def close(self) -> None:
        """Close the driver's and the twins' bus connections."""
        if not self._closed:
            self._closed = True
            self.driver.close()
            self.twins.close()

    def metadata(self) -> dict[str, object]:
        """The rig's parameters as plain data (for run metadata)."""
        from dataclasses import asdict

        def clean(x: object) -> object:
            if isinstance(x, float) and not math.isfinite(x):
                return str(x)
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list | tuple):
                return [clean(v) for v in x]
            return x

        return {
            "kind": "simulated",
            "physics_dt_s": _PHYSICS_DT_S,
            "config": clean(asdict(self.config)),
        }


class SimLinearActuator(LinearActuator):
    """The simulated ball-screw carriage (moves only while the rig advances)."""

    def __init__(self, rig: SimulatedRig) -> None:
        self._rig = rig
        self._zero_m = 0.0

    def set_speed(self, speed_m_per_s: float) -> None:
        """Carriage speed of the following moves, m/s."""
        if not (math.isfinite(speed_m_per_s) and speed_m_per_s > 0):
            raise ValueError(f"speed must be positive, got {speed_m_per_s}")
        self._rig.speed_m_per_s = speed_m_per_s

    def move_to(self, position_m: float) -> None:
        """Start a constant-speed move to ``position_m`` (m from the zero)."""
        travel = self._rig.config.travel_m
        if not (math.isfinite(position_m) and abs(position_m) <= travel):
            raise ValueError(f"position {position_m} m outside the travel ±{travel} m")
        self._rig._target_m = position_m + self._zero_m

    @property
    def position_m(self) -> float:
        """Carriage position, m."""
        return self._rig._s_m - self._zero_m

    @property
    def moving(self) -> bool:
        """Whether the carriage has not reached its target yet."""
        return self._rig._s_m != self._rig._target_m

    def stop(self) -> None:
        """Halt where it is."""
        self._rig._target_m = self._rig._s_m
        self._rig._pin(0.0)

    def zero_here(self) -> None:
        """The current position becomes the zero."""
        self._zero_m = self._rig._s_m


class SimForceTorqueSensor(ForceTorqueSensor):
    """The simulated F/T sensor on the carriage: reads the pin's constraint force."""

    def __init__(self, rig: SimulatedRig) -> None:
        self._rig = rig
        self._sensor = FtSensor(rig.config.sensor, seed=rig.config.sensor_seed)

    @property
    def mount_yaw_rad(self) -> float:
        """The simulated sensor's mounting yaw, rad."""
        return self._sensor.params.mount_yaw_rad

    def read(self) -> RigWrench:
        """One noisy reading of the force the arm applies to the sensor (sensor frame)."""
        state = self._rig.plant.state
        w = self._sensor.measure(np.asarray(state.f_constraint_n))
        return RigWrench(time_s=self._rig.time_s, force_n=w.force_n, torque_nm=w.torque_nm)
