"""Benchmark of the simulated arm's per-cycle cost (layer: benchmarks).

What the control loop pays per cycle for the simulated arm, reference path against hot path:

- plant alone, µs per 0.1 ms sub-step: ``ArmPlant.step(tau, 1e-4)`` (reference: checks, arrays,
  a ``PlantState`` per call) against ``ArmPlant.advance(law, steps=20, dt_s=1e-4)`` (plain floats);
- twins' PD law + plant, µs per sub-step: ``FirmwareTwinGroup.advance(2 ms)`` with
  ``hot_path=False`` (``_substep``: arrays in and out of the plant every sub-step) and ``True``;
- one full simulated 2 ms cycle (500 Hz), µs: the driver's exchange through ``CanArm.cycle``
  (python-can virtual bus, twins answering in lock-step, F/T sensor) plus 2 ms of physics.

Each figure is the best of several repeats, as CPU time of this thread (``time.thread_time``,
robust to other processes loading the machine) and as wall time (``time.perf_counter``). The
rigid plant is the simulated arm's (``SimArmConfig`` defaults); "elastic" adds backlash and a
finite link stiffness (its hot path runs the reference integrator without the per-call work).

    python benchmarks/simulator.py
    python benchmarks/simulator.py --repeats 9
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
import uuid
from collections.abc import Callable

from backend.control.arm import CanArm, JointCommand
from backend.control.config import SimArmConfig
from backend.control.sim_arm import SimulatedArm
from hardware.ak70_10 import SpecialFrame, encode_command, motor_model
from hardware.arm import DEFAULT_GEOMETRY
from hardware.can_driver import RawFrame
from hardware.sim import ArmPlant, PlantParams
from hardware.sim.firmware_twin import (
    FirmwareTwin,
    FirmwareTwinGroup,
    MotorStatePlantAdapter,
    TwinConfig,
)

SUBSTEP_S = 1e-4
CYCLE_S = 0.002
SUBSTEPS = round(CYCLE_S / SUBSTEP_S)

RIGID = PlantParams(viscous_nm_s_per_rad=SimArmConfig().viscous_nm_s_per_rad)
ELASTIC = dataclasses.replace(
    RIGID, backlash_rad=(0.004, 0.004), link_stiffness_nm_per_rad=(2.0e3, 2.0e3)
)
COMMAND = JointCommand(
    q_des_rad=(math.radians(32.0), math.radians(28.0)),
    kp_nm_per_rad=(30.0, 30.0),
    kd_nms_per_rad=(0.8, 0.8),
    tau_ff_nm=(0.1, -0.1),
)


def _best_us(run: Callable[[], None], per: int, repeats: int) -> tuple[float, float]:
    """Best (CPU µs, wall µs) per unit of ``run()``, which does ``per`` units."""
    cpu = wall = math.inf
    for _ in range(repeats):
        c0, w0 = time.thread_time(), time.perf_counter()
        run()
        c1, w1 = time.thread_time(), time.perf_counter()
        cpu, wall = min(cpu, (c1 - c0) / per), min(wall, (w1 - w0) / per)
    return cpu * 1e6, wall * 1e6


def _pd(q1: float, q2: float, qd1: float, qd2: float) -> tuple[float, float]:
    return (30.0 * (0.55 - q1) - 0.8 * qd1, 30.0 * (0.5 - q2) - 0.8 * qd2)


def plant_figures(params: PlantParams, repeats: int) -> tuple[tuple[float, float], ...]:
    """(reference, hot) µs per sub-step of the plant alone."""
    n = 2000
    plant = ArmPlant(params, q_rad=(0.5, 0.5))

    def reference() -> None:
        for _ in range(n):
            plant.step((0.2, -0.1), SUBSTEP_S)

    def hot() -> None:
        for _ in range(n // SUBSTEPS):
            plant.advance(_pd, steps=SUBSTEPS, dt_s=SUBSTEP_S)

    return _best_us(reference, n, repeats), _best_us(hot, n, repeats)


def group_figure(params: PlantParams, repeats: int, *, hot_path: bool) -> tuple[float, float]:
    """µs per sub-step of two twins' PD law driving the plant (no bus traffic)."""
    plant = ArmPlant(params, q_rad=(0.5, 0.5))
    twins = [FirmwareTwin(TwinConfig(motor_id=i)) for i in (1, 2)]
    with FirmwareTwinGroup(
        twins,
        channel=f"bench-{uuid.uuid4().hex[:12]}",
        plant=MotorStatePlantAdapter(plant),
        hot_path=hot_path,
    ) as group:
        for i in (1, 2):
            group.handle(RawFrame(i, SpecialFrame.ENTER_MOTOR_MODE.data), 0.0)
            frame = encode_command(
                motor_model("AK70-10"),
                p_des_rad=0.55,
                v_des_rad_per_s=0.0,
                kp_nm_per_rad=30.0,
                kd_nms_per_rad=0.8,
                t_ff_nm=0.1,
            )
            group.handle(RawFrame(i, frame.data), 0.0)
        cycles = 100

        def run() -> None:
            for _ in range(cycles):
                group.advance(CYCLE_S)

        return _best_us(run, cycles * SUBSTEPS, repeats)


def cycle_figures(
    repeats: int, *, hot_path: bool
) -> tuple[tuple[float, float], tuple[float, float]]:
    """µs per driver exchange and per full 2 ms cycle of the control loop's simulated arm."""
    arm = SimulatedArm(SimArmConfig(), DEFAULT_GEOMETRY)
    arm.twins.hot_path = hot_path
    try:
        arm.enable()
        cycles = 100

        def exchange() -> None:
            for _ in range(cycles):
                CanArm.cycle(arm, COMMAND)  # without the wall-clock-driven physics

        def full() -> None:
            for _ in range(cycles):
                CanArm.cycle(arm, COMMAND)
                arm.twins.advance(CYCLE_S)

        return _best_us(exchange, cycles, repeats), _best_us(full, cycles, repeats)
    finally:
        arm.close()


def _fmt(fig: tuple[float, float]) -> str:
    return f"{fig[0]:8.1f} cpu {fig[1]:8.1f} wall"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--repeats", type=int, default=5, help="repeats, best taken (5)")
    args = p.parse_args(argv)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'figure (µs)':<44} {'reference path':>26}   {'hot path':>26}")
    for name, params in (("rigid", RIGID), ("elastic", ELASTIC)):
        ref, hot = plant_figures(params, args.repeats)
        print(f"{'plant alone, per sub-step, ' + name:<44} {_fmt(ref)}   {_fmt(hot)}")
        ref, hot = (group_figure(params, args.repeats, hot_path=h) for h in (False, True))
        print(f"{'twins PD + plant, per sub-step, ' + name:<44} {_fmt(ref)}   {_fmt(hot)}")
    (ref_x, ref_c), (hot_x, hot_c) = (
        cycle_figures(args.repeats, hot_path=h) for h in (False, True)
    )
    print(f"{'driver exchange (CanArm.cycle), rigid':<44} {_fmt(ref_x)}   {_fmt(hot_x)}")
    print(f"{'full 2 ms cycle (exchange + physics), rigid':<44} {_fmt(ref_c)}   {_fmt(hot_c)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
