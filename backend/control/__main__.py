"""Run the control process alone with a live status line (layer: backend control process, CLI).

    python -m backend.control              # simulated arm (default)
    python -m backend.control --can can0   # the real arm on SocketCAN can0
    python -m backend.control --rate 1000 --seconds 10

The motors stay disarmed: this CLI never arms (no motion at start-up; arming is the therapist's
action in the dashboard). Ctrl-C stops the process, which leaves the arm in the safe state.
Angles are shown in degrees (the UI edge); everything inside is SI.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

from backend.control.config import CanArmConfig, ControlConfig, LoopConfig, SimArmConfig
from backend.control.ipc import ControlClient
from backend.control.messages import StateSnapshot

_log = logging.getLogger("backend.control")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m backend.control",
        description=(
            "Run the control process (the fixed-rate loop that owns the CAN bus) alone, with a "
            "live status line: rate, mode, joint angles in degrees, faults. It never arms the "
            "motors. Research use only - not a medical device."
        ),
    )
    arm = p.add_mutually_exclusive_group()
    arm.add_argument(
        "--sim", action="store_true", help="simulated arm on the virtual bus (the default)"
    )
    arm.add_argument("--can", metavar="CHANNEL", help="real arm on this SocketCAN channel")
    p.add_argument("--rate", type=float, default=500.0, help="loop rate, Hz (default 500)")
    p.add_argument(
        "--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)"
    )
    p.add_argument("--verbose", action="store_true", help="log every event")
    return p


def status_line(s: StateSnapshot) -> str:
    """One status line (degrees at the UI edge)."""
    q_deg = ", ".join(f"{math.degrees(x):7.2f}" for x in s.q_rad)
    faults = ",".join(str(f.code) for f in s.latched_faults) or "none"
    st = s.stats
    return (
        f"{st.rate_hz:6.1f} Hz  err p99 {st.period_error_p99_s * 1e3:5.2f} ms  "
        f"mode {s.mode:<16} {'ARMED' if s.armed else 'safe '}  q [{q_deg}] deg  "
        f"cpu {st.cpu_share * 100:4.0f}%  faults {faults}"
    )


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(message)s",
    )
    arm = CanArmConfig(channel=args.can) if args.can else SimArmConfig()
    config = ControlConfig(arm=arm, loop=LoopConfig(rate_hz=args.rate))
    client = ControlClient(config)
    client.start()
    t_end = math.inf if args.seconds is None else time.monotonic() + args.seconds
    try:
        while time.monotonic() < t_end and client.alive:
            s = client.latest_state()
            for e in client.drain_events():
                _log.info("event %d %s: %s", e.seq, e.kind, e.message)
            if s is not None:
                sys.stdout.write("\r" + status_line(s))
                sys.stdout.flush()
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        client.stop()
        sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
