"""Benchmark of the device e-stop's read in the control cycle (layer: benchmarks).

Prints what one cycle's read of the button costs (``DeviceEStopMonitor.update``: the opening
edge flag plus the line's level through gpiozero), in µs and as a share of the 500 Hz loop's
2 ms period. With gpiozero's ``MockFactory`` (the default here) it is the Python path alone;
on the Pi, ``--factory default`` measures gpiozero's own choice (lgpio, native, …) with its
register read. Nothing is asserted.

    python benchmarks/device_estop.py                     # 20 000 reads on mock pins
    python benchmarks/device_estop.py --factory default   # on the Pi
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from gpiozero import Device
from gpiozero.pins.mock import MockFactory

from backend.control.config import DeviceEStopConfig
from backend.control.device_estop import open_device_estop

PIN = 17


def _figures(name: str, samples_s: np.ndarray) -> None:
    us = samples_s * 1e6
    p50, p99, p999 = np.percentile(us, [50.0, 99.0, 99.9])
    print(
        f"{name}: n={len(us)}  p50 {p50:.2f} µs  p99 {p99:.2f} µs  p99.9 {p999:.2f} µs  "
        f"max {us.max():.2f} µs  (p50 = {p50 / 2000 * 100:.3f} % of a 2 ms cycle)"
    )


def _reads(n: int) -> None:
    monitor = open_device_estop(DeviceEStopConfig(pin_bcm=PIN), real_arm=False)
    if isinstance(Device.pin_factory, MockFactory):
        Device.pin_factory.pin(PIN).drive_low()
    times = np.empty(n)
    t = time.monotonic()
    for i in range(n):
        t0 = time.perf_counter()
        monitor.update(t + i * 0.002)
        times[i] = time.perf_counter() - t0
    monitor.close()
    _figures("button read (update) per cycle", times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reads", type=int, default=20_000)
    p.add_argument(
        "--factory",
        choices=("mock", "default"),
        default="mock",
        help="gpiozero's MockFactory (default) or gpiozero's own choice (on the Pi)",
    )
    args = p.parse_args()
    if args.factory == "mock":
        Device.pin_factory = MockFactory()
    else:
        Device.ensure_pin_factory()
    print(f"pin factory: {type(Device.pin_factory).__name__}")
    _reads(args.reads)


if __name__ == "__main__":
    main()
