"""The simulated arm and its simulation inputs (layer: backend control process, on top of the
simulator in :mod:`hardware.sim`).

- :class:`SimulatedArm` — the *same* :class:`~backend.control.arm.CanArm` and driver over
  python-can's virtual bus, talking to the firmware twins (:mod:`hardware.sim.firmware_twin`)
  that drive the arm plant (:mod:`hardware.sim.plant`).
- :class:`ArmSimulation` — its :class:`~backend.control.arm.Simulation` (``arm.simulation``):
  the simulation commands the control loop hands on (an external endpoint force, the rig's
  pin, fault injection for tests), and what acts inside each of the arm's exchanges, before
  its frames go out: an injected stall of the cycle, then the virtual patient's hand force.

Built by :func:`backend.control.arm.make_arm` from a
:class:`~backend.control.config.SimArmConfig`; the simulator itself (:mod:`hardware.sim`) is
imported only when a simulated arm is built.
"""

from __future__ import annotations

import errno
import logging
import math
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from backend.control.arm import ArmFault, ArmFaultKind, ArmReading, CanArm, JointCommand
from backend.control.config import Pair, SimArmConfig
from backend.control.controllers import ModeManager
from backend.control.estimator import ArmState
from backend.control.messages import InjectFault, PinEndpoint, SetExternalForce
from hardware.ak70_10 import motor_model
from hardware.arm import ArmGeometry
from hardware.can_driver import BusConfig, DriverSettings, MotorBus, MotorConfig, open_bus

__all__ = ["ArmSimulation", "SimulatedArm"]

_log = logging.getLogger(__name__)

_PHYSICS_DT_S = 1e-4  # the twins' physics sub-step (FirmwareTwinGroup's default)
_MAX_ADVANCE_S = 0.05  # a stalled loop lets simulated time slip rather than catch up in a burst
_MAX_STALL_S = 5.0  # the longest injected stall of one cycle
_THREAD_SWITCH_INTERVAL_S = 2e-4


class _FlakyBus:
    """A python-can bus proxy whose ``send`` can be made to fail (transmit-failure injection).

    Raises ``OSError(ENOBUFS)``, what SocketCAN raises when nothing ACKs; the driver wraps it.
    """

    def __init__(self, bus: Any, after_send: Callable[[], None] | None = None) -> None:
        self._bus = bus
        self.fail_sends = False
        self._after_send = after_send

    def send(self, msg: Any, timeout: float | None = None) -> None:
        if self.fail_sends:
            raise OSError(errno.ENOBUFS, "No buffer space available (injected)")
        self._bus.send(msg, timeout=timeout)
        if self._after_send is not None:
            self._after_send()

    def recv(self, timeout: float | None = None) -> Any:
        return self._bus.recv(timeout=timeout)

    @property
    def state(self) -> Any:
        return self._bus.state

    def shutdown(self) -> None:
        self._bus.shutdown()


class SimulatedArm(CanArm):
    """:class:`CanArm` over the virtual bus, talking to firmware twins that drive the arm plant.

    The control loop's driver exchanges frames with the twins over the virtual bus exactly as
    with real motors. ``SimArmConfig.twin_mode`` says who runs the twins: ``"lockstep"`` —
    they handle each frame as it is sent, in the caller's thread, and the plant advances by the
    elapsed wall time (capped at ``_MAX_ADVANCE_S``) before an exchange's first frame is
    answered (the reading is stamped with that plant time) and after each exchange (so that
    it keeps moving when a send fails); ``"thread"`` —
    ``FirmwareTwinGroup.start``'s real-time thread.

    :attr:`simulation` (an :class:`ArmSimulation`) acts at the start of every exchange
    (:meth:`enable`, :meth:`cycle`, :meth:`safe_state`), before the first frame goes out.

    Args:
        config: the simulated arm's configuration.
        geometry: the arm's geometry (the plant's).
    """

    def __init__(self, config: SimArmConfig, geometry: ArmGeometry) -> None:
        # Imported here: the simulator is loaded only when a simulated arm is built.
        from hardware.sim import ArmPlant, FtSensor, PlantParams
        from hardware.sim.firmware_twin import (
            FirmwareTwin,
            FirmwareTwinGroup,
            MotorStatePlantAdapter,
            TwinConfig,
        )

        channel = config.channel or f"rehab-sim-{uuid.uuid4().hex[:12]}"
        self.channel = channel
        self.config = config
        cal = config.calibration
        q_motor = [cal.joints[i].motor_from_joint_rad(config.q_initial_rad[i]) for i in (0, 1)]
        # The plant's q is the motors' output-shaft angle: identity calibration by default.
        self.plant = ArmPlant(
            PlantParams(geometry=geometry, viscous_nm_s_per_rad=config.viscous_nm_s_per_rad),
            q_rad=q_motor,
        )
        twins = [
            FirmwareTwin(
                TwinConfig(
                    motor_id=j.motor_id,
                    seed=j.motor_id,
                    reply_arbitration_id=config.reply_arbitration_id,
                )
            )
            for j in cal.joints
        ]
        self.twins = FirmwareTwinGroup(
            twins, channel=channel, plant=MotorStatePlantAdapter(self.plant)
        )
        self._sensor = FtSensor(seed=0) if config.with_ft_sensor else None
        self._lock = self.twins.lock
        if config.pinned:
            self.plant.pin_endpoint(self.plant.state.p_m)
        self._lockstep = config.twin_mode == "lockstep"
        self._closed = False
        self._flaky = _FlakyBus(
            open_bus(BusConfig(interface="virtual", channel=channel)),
            self._answer if self._lockstep else None,
        )
        self._last_advance_s = time.monotonic()
        self._sample_t_s: float | None = None  # the plant's time of this exchange's replies
        self._sim_errors: list[str] = []
        driver = MotorBus(
            self._flaky,  # type: ignore[arg-type]  # duck-typed python-can bus proxy
            [
                MotorConfig(motor_id=j.motor_id, model=motor_model("AK70-10"), name=j.name)
                for j in cal.joints
            ],
            settings=DriverSettings(
                reply_timeout_s=config.reply_timeout_s, miss_threshold=config.miss_threshold
            ),
        )
        super().__init__(
            driver, cal, force_sensor=self._read_sensor if self._sensor is not None else None
        )
        self._simulation = ArmSimulation(self)
        if not self._lockstep:
            # The twins run in a thread of this process: hand the GIL over quickly so their
            # replies are not held back by the default 5 ms switch interval (process-wide). In
            # lock-step mode there is no such thread, and a short interval only hands the GIL
            # to the IPC queues' feeder threads in the middle of a cycle.
            sys.setswitchinterval(_THREAD_SWITCH_INTERVAL_S)
            self.twins.start()

    @property
    def simulation(self) -> ArmSimulation:
        """The simulation inputs and test hooks (:class:`ArmSimulation`)."""
        return self._simulation

    # ------------------------------------------------------------------ lock-step driving

    def _answer(self) -> None:
        """Lock-step: at an exchange's first frame the plant runs up to now under the commands
        it had; then the twins take the frame just sent and put their replies on the bus.

        A motor answers with its state when its frame arrives, so the reading is stamped with
        the plant's time of that state (``_after``), not with the driver's clock: the physics
        step itself takes ~1 ms (more on a busy machine) between the two. Advancing only after
        the exchange, as this did before, made every reading the previous cycle's state with
        this cycle's time: an uneven cycle showed as a speed dip and a spike (false speed
        peaks in the measures under CPU load).
        """
        if self._sample_t_s is None and not self._closed:
            self._advance()
            self._sample_t_s = self._last_advance_s
        try:
            self.twins.poll(time.monotonic())
        except Exception as exc:  # noqa: BLE001 - a simulator error is a fault value (no reply), not a crash
            self._sim_errors.append(f"firmware twin: {exc!r}")

    def _advance(self) -> None:
        """Run the plant for the wall time since the last advance (the plant's time is then
        ``_last_advance_s``: the sub-step remainder is kept for the next one)."""
        now = time.monotonic()
        dt = min(now - self._last_advance_s, _MAX_ADVANCE_S)
        self._last_advance_s = now
        steps = math.floor(dt / _PHYSICS_DT_S)
        if steps > 0:
            try:
                self.twins.advance(steps * _PHYSICS_DT_S, now_s=now)
            except Exception as exc:  # noqa: BLE001 - a simulator error is a fault value, not a crash
                self._sim_errors.append(f"plant: {exc!r}")
            self._last_advance_s -= dt - steps * _PHYSICS_DT_S  # keep the remainder

    def _after(self, reading: ArmReading) -> ArmReading:
        sample_t_s, self._sample_t_s = self._sample_t_s, None
        if self._lockstep and not self._closed:
            if sample_t_s is not None:
                reading = replace(reading, t_monotonic_s=sample_t_s)
            self._advance()  # the plant keeps moving when no frame went out (a failed send)
        err = self.twins.thread_error
        if err is not None:
            self._sim_errors.append(f"firmware twin thread: {err!r}")
        while self._sim_errors:
            fault = ArmFault(
                ArmFaultKind.SIMULATOR_ERROR, None, time.monotonic(), self._sim_errors.pop(0)
            )
            reading = reading.with_faults(fault)
        return reading

    def _before(self) -> None:
        """The simulation's inputs of this exchange (:meth:`ArmSimulation.before_exchange`)."""
        try:
            self._simulation.before_exchange()
        except Exception as exc:  # noqa: BLE001 - a simulator error is a fault value, not a crash
            self._sim_errors.append(f"simulation inputs: {exc!r}")

    def cycle(self, command: JointCommand) -> ArmReading:
        """The simulation's inputs, one exchange, then (lock-step) the plant runs for the time
        since the last one."""
        self._before()
        return self._after(super().cycle(command))

    def enable(self) -> ArmReading:
        """The simulation's inputs, :meth:`CanArm.enable`, then (lock-step) the plant
        advances."""
        self._before()
        return self._after(super().enable())

    def safe_state(self) -> ArmReading:
        """The simulation's inputs, :meth:`CanArm.safe_state`, then (lock-step) the plant
        advances. Never raises."""
        self._before()
        reading = super().safe_state()
        try:
            return self._after(reading)
        except Exception:  # noqa: BLE001 - safe_state never raises: log, return the reading
            _log.exception("simulator step failed in safe_state")
            return reading

    # ------------------------------------------------------------------ simulation hooks

    def set_external_force_n(self, f_on_arm_n: Pair) -> None:
        """Hold a force on the endpoint (the virtual patient's hand), base frame, on the arm, N."""
        f = np.asarray(f_on_arm_n, dtype=np.float64)
        if f.shape != (2,) or not np.all(np.isfinite(f)):
            raise ValueError(f"external force must be two finite numbers, got {f_on_arm_n!r}")
        if float(np.hypot(f[0], f[1])) > self.config.max_external_force_n:
            raise ValueError(
                f"external force {f_on_arm_n!r} N exceeds the simulator's "
                f"{self.config.max_external_force_n} N"
            )
        with self._lock:
            self.plant.set_external_force(f)

    def pin_endpoint(self, p_m: Pair | None) -> None:
        """Hold the endpoint on the rig's stiff pin at ``p_m`` (m), or release it (``None``)."""
        with self._lock:
            if p_m is None:
                self.plant.release_pin()
            else:
                self.plant.pin_endpoint(p_m)

    def inject_motor_fault(self, joint: int, **changes: object) -> None:
        """Change a twin's ``FaultInjection`` fields (e.g. ``silent=True``, ``error_code=2``)."""
        self.twins.set_faults(self._cal.joints[joint].motor_id, **changes)

    def reset_pose(self, q_rad: Pair) -> None:
        """Put the plant at rest at joint angles ``q_rad`` (tests; identity calibration)."""
        cal = self._cal.joints
        q_motor = [cal[i].motor_from_joint_rad(q_rad[i]) for i in (0, 1)]
        with self._lock:
            self.plant.reset(q_motor)
            for i, twin in enumerate(self.twins.twins.values()):
                twin.state.q_rad, twin.state.qd_rad_per_s = q_motor[i], 0.0

    def set_transmit_failure(self, failing: bool) -> None:
        """Make every ``send`` fail (as SocketCAN with ENOBUFS) or work again."""
        self._flaky.fail_sends = failing

    def clear_injected_faults(self) -> None:
        """Clear every injected fault."""
        self.twins.reset_faults()
        self._flaky.fail_sends = False

    def plant_q_rad(self) -> Pair:
        """The plant's true link-side joint angles, rad (for tests)."""
        with self._lock:
            q = self.plant.state.q_rad
        return (float(q[0]), float(q[1]))

    def _read_sensor(self) -> Pair | None:
        if self._sensor is None:
            return None
        err = self.twins.thread_error
        if err is not None:
            raise RuntimeError(f"firmware twin thread died: {err!r}")
        with self._lock:
            f_on_arm_n = self.plant.endpoint_force_n()  # = state.f_endpoint_n, no snapshot
        return self._sensor.measure_planar_n(f_on_arm_n)

    def close(self) -> None:
        """Stop the twins and close both bus connections."""
        if self._closed:
            return
        self._closed = True
        super().close()
        self.twins.close()


# ------------------------------------------------------------------------------ simulation


class ArmSimulation:
    """A simulated arm's :class:`~backend.control.arm.Simulation`: the simulation commands, an
    injected stall and the virtual patient's hand.

    Args:
        arm: the simulated arm (which calls :meth:`before_exchange` at each exchange).
    """

    def __init__(self, arm: SimulatedArm) -> None:
        self._arm = arm
        self._stall_s = 0.0
        self._patient: tuple[ModeManager, Callable[[], ArmState]] | None = None
        self._pushing = False

    def apply(
        self, command: SetExternalForce | PinEndpoint | InjectFault, *, motors_enabled: bool
    ) -> str | None:
        """Carry out one simulation command; returns the SIMULATION event's text (None: none).

        Raises:
            ValueError: refused: a bad force, test hooks disabled
                (``SimArmConfig.test_hooks``), a pose reset while the motors are enabled.
        """
        if isinstance(command, SetExternalForce):
            self._arm.set_external_force_n(command.f_on_arm_n)
            return None
        if isinstance(command, PinEndpoint):
            self._arm.pin_endpoint(command.p_m)
            return None
        self._inject(command, motors_enabled=motors_enabled)
        return f"injected: {command}"

    def follow_patient(self, modes: ModeManager, state: Callable[[], ArmState]) -> None:
        """Push with the running exercise's virtual patient (``modes.exercise``) at the loop's
        latest ``state()`` before every exchange (see :meth:`before_exchange`)."""
        self._patient = (modes, state)

    def before_exchange(self) -> None:
        """At the start of an exchange: an injected stall (an artificial overrun of this cycle),
        then the virtual patient's hand force (cleared once the exercise has none)."""
        if self._stall_s > 0.0:
            stall_s, self._stall_s = self._stall_s, 0.0
            time.sleep(stall_s)
        if self._patient is None:
            return
        modes, state = self._patient
        exercise = modes.exercise
        force = None if exercise is None else exercise.patient_force_n(state())
        if force is not None:
            self._arm.set_external_force_n(force)
            self._pushing = True
        elif self._pushing:
            self._arm.set_external_force_n((0.0, 0.0))
            self._pushing = False

    def _inject(self, cmd: InjectFault, *, motors_enabled: bool) -> None:
        arm = self._arm
        if not arm.config.test_hooks:
            raise ValueError("test hooks are disabled (SimArmConfig.test_hooks)")
        if cmd.clear:
            arm.clear_injected_faults()
        if cmd.joint is not None:
            changes = {
                k: v
                for k, v in (
                    ("silent", cmd.silent),
                    ("drop_next", cmd.drop_next),
                    ("error_code", cmd.error_code),
                    ("temperature_c", cmd.temperature_c),
                )
                if v is not None
            }
            if changes:
                arm.inject_motor_fault(cmd.joint, **changes)
        if cmd.transmit_failure is not None:
            arm.set_transmit_failure(cmd.transmit_failure)
        if cmd.reset_pose_rad is not None:
            if motors_enabled:
                raise ValueError("reset_pose_rad only while disarmed")
            arm.reset_pose(cmd.reset_pose_rad)
        if cmd.loop_delay_s > 0.0:
            self._stall_s = min(cmd.loop_delay_s, _MAX_STALL_S)
