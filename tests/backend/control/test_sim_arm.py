"""The simulated arm in lock-step mode: a reading is stamped with the plant's time of the state
it carries, whatever the physics step and the gaps between cycles cost (real virtual bus,
firmware twins and plant, in-process)."""

from __future__ import annotations

import math
import random
import time
import uuid

from backend.control.arm import JointCommand
from backend.control.config import SimArmConfig
from backend.control.sim_arm import SimulatedArm
from hardware.arm import DEFAULT_GEOMETRY


def test_readings_carry_the_plant_time_of_their_state() -> None:
    arm = SimulatedArm(
        SimArmConfig(channel=f"stamp-{uuid.uuid4().hex[:10]}", with_ft_sensor=False),
        DEFAULT_GEOMETRY,
    )
    rng = random.Random(0)
    advance, poll = arm.twins.advance, arm.twins.poll
    sim_time_at_reply: list[float] = []

    def slow_advance(duration_s: float, *, now_s: float | None = None) -> None:
        advance(duration_s, now_s=now_s)
        time.sleep(rng.uniform(0.0, 0.003))  # a physics step on a busy machine

    def recording_poll(now_s: float, *, timeout_s: float = 0.0) -> int:
        sim_time_at_reply.append(arm.twins.sim_time_s)
        return poll(now_s, timeout_s=timeout_s)

    arm.twins.advance = slow_advance  # type: ignore[method-assign]
    arm.twins.poll = recording_poll  # type: ignore[method-assign]
    try:
        arm.enable()
        offsets: list[float] = []
        for _ in range(40):
            time.sleep(rng.uniform(0.0, 0.004))  # uneven cycles
            sim_time_at_reply.clear()
            reading = arm.cycle(JointCommand(kd_nms_per_rad=(0.1, 0.1)))
            assert all(reading.fresh)
            # both motors answered with the state of one plant time
            assert len(sim_time_at_reply) == 2
            assert sim_time_at_reply[0] == sim_time_at_reply[1]
            offsets.append(reading.t_monotonic_s - sim_time_at_reply[0])
        # wall clock minus plant time is one constant (no slip: every gap was < 50 ms)
        assert max(offsets) - min(offsets) < 1e-6, offsets
        assert all(math.isfinite(x) for x in offsets)
    finally:
        arm.close()
