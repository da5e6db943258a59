"""The control loop over the ``Arm`` protocol: the same cycle for the real and the simulated arm.

A real :class:`CanArm` (the driver, the virtual bus and the firmware twins a simulated arm
drives, without the simulated arm's ``simulation``) refuses every simulation command with an
event and changes nothing in the simulated world; the simulated arm carries them out.
"""

from __future__ import annotations

import queue
import threading
import time
import uuid
from typing import cast

import pytest

from backend.control import messages as m
from backend.control.arm import ArmFaultKind, CanArm, JointCommand
from backend.control.config import ControlConfig, SimArmConfig
from backend.control.controllers import ModeManager
from backend.control.estimator import ArmState, estimate_state
from backend.control.loop import Channels, ControlLoop
from backend.control.sim_arm import SimulatedArm
from hardware.arm import DEFAULT_GEOMETRY


def _channels() -> Channels:
    return Channels(
        commands=queue.Queue(),
        snapshots=queue.Queue(),
        events=queue.Queue(),
        blackbox=queue.Queue(),
        ready=threading.Event(),
        stop=threading.Event(),
    )


def _events(channels: Channels) -> list[m.Event]:
    out: list[m.Event] = []
    while True:
        try:
            out.append(channels.events.get_nowait())
        except queue.Empty:
            return out


def _sim_arm(**config: object) -> SimulatedArm:
    return SimulatedArm(
        SimArmConfig(channel=f"loop-arm-{uuid.uuid4().hex[:10]}", **config),  # type: ignore[arg-type]
        DEFAULT_GEOMETRY,
    )


def test_a_real_arm_refuses_simulation_commands_and_the_world_stays_as_it_was() -> None:
    sim = _sim_arm(with_ft_sensor=False)
    try:
        arm = CanArm(sim.driver, sim.config.calibration)  # the real arm's class, no simulation
        assert arm.simulation is None
        channels = _channels()
        loop = ControlLoop(ControlConfig(arm=sim.config), arm, channels)
        assert not loop.simulated
        for cmd in (
            m.SetExternalForce(f_on_arm_n=(0.0, 20.0)),
            m.PinEndpoint(p_m=(0.3, 0.2)),
            m.InjectFault(joint=0, silent=True),
        ):
            channels.commands.put(cmd)
        loop.cycle(time.monotonic())
        rejected = [e for e in _events(channels) if e.kind is m.EventKind.COMMAND_REJECTED]
        assert [e.message for e in rejected] == [
            "SetExternalForce: simulation only",
            "PinEndpoint: simulation only",
            "InjectFault: simulation only",
        ]
        assert loop.snapshot(loop.state, time.monotonic()).simulated is False
        assert tuple(sim.plant.endpoint_force_n()) == (0.0, 0.0)
        assert not sim.plant.pinned
        assert all(arm.cycle(JointCommand.zero()).fresh)  # motor 1 was not silenced
    finally:
        sim.close()


def test_the_simulated_arm_carries_out_simulation_commands_from_the_loop() -> None:
    arm = _sim_arm(with_ft_sensor=False, test_hooks=True)
    channels = _channels()
    loop = ControlLoop(ControlConfig(arm=arm.config), arm, channels)
    try:
        assert loop.simulated
        channels.commands.put(m.SetExternalForce(f_on_arm_n=(0.0, 20.0)))
        channels.commands.put(m.InjectFault(joint=0, silent=True))
        loop.cycle(time.monotonic())
        events = _events(channels)
        assert [e.kind for e in events] == [m.EventKind.SIMULATION]
        assert events[0].message.startswith("injected: InjectFault(")
        assert tuple(arm.plant.endpoint_force_n()) == (0.0, 20.0)
        assert loop.snapshot(loop.state, time.monotonic()).simulated is True
    finally:
        loop.shutdown()


def test_simulation_refusals_name_the_reason() -> None:
    hooks_off = _sim_arm(with_ft_sensor=False)
    hooks_on = _sim_arm(with_ft_sensor=False, test_hooks=True)
    try:
        with pytest.raises(ValueError, match="test hooks are disabled"):
            hooks_off.simulation.apply(m.InjectFault(joint=0, silent=True), motors_enabled=False)
        with pytest.raises(ValueError, match="only while disarmed"):
            hooks_on.simulation.apply(m.InjectFault(reset_pose_rad=(0.1, 0.2)), motors_enabled=True)
        with pytest.raises(ValueError, match="exceeds the simulator's"):
            hooks_on.simulation.apply(
                m.SetExternalForce(f_on_arm_n=(0.0, 1000.0)), motors_enabled=False
            )
        assert hooks_on.simulation.apply(m.PinEndpoint(p_m=None), motors_enabled=False) is None
    finally:
        hooks_off.close()
        hooks_on.close()


def test_an_injected_stall_delays_the_next_exchange_once() -> None:
    arm = _sim_arm(with_ft_sensor=False, test_hooks=True)
    try:
        arm.simulation.apply(m.InjectFault(loop_delay_s=0.2), motors_enabled=False)
        t0 = time.monotonic()
        reading = arm.cycle(JointCommand.zero())
        assert time.monotonic() - t0 >= 0.2
        assert all(reading.fresh)
        assert not reading.faults
    finally:
        arm.close()


class _PushyExercise:
    """An exercise whose virtual patient pushes harder than the simulator accepts."""

    def patient_force_n(self, state: ArmState) -> tuple[float, float]:
        return (0.0, 1000.0)


class _PushyModes:
    exercise = _PushyExercise()


def test_a_failing_simulation_input_is_a_fault_value_not_a_crash() -> None:
    arm = _sim_arm(with_ft_sensor=False)
    try:
        state = estimate_state(DEFAULT_GEOMETRY, arm.cycle(JointCommand.zero()))
        arm.simulation.follow_patient(cast(ModeManager, _PushyModes()), lambda: state)
        reading = arm.cycle(JointCommand.zero())
        assert [f.kind for f in reading.faults] == [ArmFaultKind.SIMULATOR_ERROR]
        assert "exceeds the simulator's" in reading.faults[0].message
        assert tuple(arm.plant.endpoint_force_n()) == (0.0, 0.0)
    finally:
        arm.close()
