"""Test helpers for the control process: a bus monitor and an armed in-process client."""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from backend.control import (
    ControlClient,
    ControlConfig,
    ControllerConfig,
    SafetyLimits,
    SimArmConfig,
    StateSnapshot,
    SupervisorConfig,
)
from backend.control import messages as m
from backend.control.estop_flag import EStopFlag
from hardware.ak70_10 import (
    CODECS,
    CommandValues,
    MotorReply,
    SpecialFrame,
    decode_command,
    decode_reply,
    motor_model,
)
from hardware.can_driver import BusConfig, FramePort

MODEL = motor_model("AK70-10")
TOKEN = "therapist-session-1"
T_QUANTUM_NM = MODEL.t_nm.span / 4095


@dataclass(frozen=True)
class Seen:
    """One frame the monitor saw."""

    t_monotonic_s: float
    motor_id: int
    command: CommandValues | None
    special: SpecialFrame | None
    reply: MotorReply | None


class BusMonitor:
    """A second listener on the virtual bus: decodes every frame (commands on IDs 1-2, replies
    on ID 0 as the simulated arm's twins are configured)."""

    def __init__(self, channel: str) -> None:
        self._port = FramePort.open(BusConfig(interface="virtual", channel=channel))
        self.seen: list[Seen] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        codec = CODECS["mit_v1"]
        while not self._stop.is_set():
            frame = self._port.recv(0.05)
            if frame is None:
                continue
            now = time.monotonic()
            if frame.arbitration_id == 0:
                self.seen.append(
                    Seen(now, frame.data[0], None, None, decode_reply(MODEL, frame.data))
                )
                continue
            special = codec.classify(frame.data)
            cmd = None if special is not None else decode_command(MODEL, frame.data)
            self.seen.append(Seen(now, frame.arbitration_id, cmd, special, None))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._port.close()

    def commands(self, since_s: float = -math.inf) -> list[Seen]:
        return [s for s in list(self.seen) if s.command is not None and s.t_monotonic_s >= since_s]

    def specials(self, kind: SpecialFrame, since_s: float = -math.inf) -> list[Seen]:
        return [s for s in list(self.seen) if s.special is kind and s.t_monotonic_s >= since_s]

    def violations(self, limits: SafetyLimits) -> list[str]:
        """Every command frame outside the limits (with quantisation tolerances)."""
        bad: list[str] = []
        last: dict[int, MotorReply] = {}
        for s in list(self.seen):
            if s.reply is not None:
                last[s.motor_id] = s.reply
                continue
            c = s.command
            if c is None:
                continue
            j = s.motor_id - 1
            if not 0.0 <= c.kp_nm_per_rad <= limits.kp_max_nm_per_rad[j] + 0.2:
                bad.append(f"kp {c}")
            if not 0.0 <= c.kd_nms_per_rad <= limits.kd_max_nms_per_rad[j] + 0.002:
                bad.append(f"kd {c}")
            if abs(c.t_ff_nm) > limits.tau_max_nm[j] + 0.02:
                bad.append(f"t_ff {c}")
            if c.kp_nm_per_rad > 0.2 and not (
                limits.q_min_rad[j] - 0.01 <= c.p_des_rad <= limits.q_max_rad[j] + 0.01
            ):
                bad.append(f"p_des outside the walls {c}")
            r = last.get(s.motor_id)
            if r is not None:
                tau = (
                    c.kp_nm_per_rad * (c.p_des_rad - r.p_rad)
                    + c.kd_nms_per_rad * (c.v_des_rad_per_s - r.v_rad_per_s)
                    + c.t_ff_nm
                )
                if abs(tau) > limits.tau_max_nm[j] + 0.3:
                    bad.append(f"torque {tau:.2f} N·m {c} at {r}")
        return bad


def is_zero_gain(c: CommandValues) -> bool:
    return c.kp_nm_per_rad == 0.0 and c.kd_nms_per_rad == 0.0 and abs(c.t_ff_nm) <= T_QUANTUM_NM


def sim_config(**supervisor: object) -> ControlConfig:
    """A simulated arm with test hooks. The overrun watchdog's count and share limits are
    relaxed (a loaded 2-core test machine misses deadlines); its stall limit stays."""
    sup = {
        "auto_confirm_calibration": True,
        "max_consecutive_overruns": 1_000_000,
        "overrun_share_max": 1.0,
        "max_cycle_gap_s": 0.5,
        **supervisor,
    }
    return ControlConfig(
        arm=SimArmConfig(channel=f"test-{uuid.uuid4().hex[:10]}", test_hooks=True),
        supervisor=SupervisorConfig(**sup),  # type: ignore[arg-type]
        controller=ControllerConfig(ramp_s=0.2),
    )


class Heartbeats:
    """Sends the session's heartbeat every 50 ms until stopped."""

    def __init__(self, client: ControlClient, token: str = TOKEN) -> None:
        self._client, self._token = client, token
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._client.send(m.Heartbeat(session_token=self._token))
            except Exception:  # noqa: BLE001 - test helper thread: stop once the client is gone
                return
            self._stop.wait(0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


def wait(
    client: ControlClient, pred: Callable[[StateSnapshot], bool], t: float = 10.0
) -> StateSnapshot:
    # A deadline, not a speed: the simulated loop runs slower on a loaded machine (its time
    # is its cycles), so every wait gets at least a minute before it counts as a failure.
    return client.wait_for(pred, timeout_s=max(t, 60.0))


def arm_and_hold(client: ControlClient) -> StateSnapshot:
    """Wait for the lease, ARM, and wait until HOLD has ramped in."""
    wait(client, lambda s: s.lease_held)
    client.send(m.Arm(session_token=TOKEN))
    return wait(client, lambda s: s.armed and s.ramp_progress >= 1.0)


@contextmanager
def running(
    config: ControlConfig, estop_flag: EStopFlag | None = None
) -> Iterator[tuple[ControlClient, BusMonitor, Heartbeats]]:
    """An in-process control loop with a bus monitor and heartbeats."""
    assert isinstance(config.arm, SimArmConfig)
    assert config.arm.channel
    monitor = BusMonitor(config.arm.channel)
    client = ControlClient(config, in_process=True, estop_flag=estop_flag).start()
    beats = Heartbeats(client)
    try:
        yield client, monitor, beats
    finally:
        beats.stop()
        client.stop()
        monitor.close()
