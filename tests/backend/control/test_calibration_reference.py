"""Homing check (SAFETY.md rule 3): on the real arm, calibration is confirmed only while every
joint reads near its reference pose, so a joint off by a whole motor turn (36 deg at 10:1)
after power-up is refused, with its reading."""

from __future__ import annotations

import math
import time

from backend.control import messages as m
from tests.backend.control.helpers import TOKEN, running, sim_config, wait


def test_calibration_is_refused_away_from_the_reference_and_confirmed_at_it() -> None:
    config = sim_config(auto_confirm_calibration=False, calibration_reference_rad=(0.0, 0.0))
    with running(config) as (client, _monitor, _beats):
        # a joint one motor turn (36 deg) away from the reference
        client.send(m.InjectFault(reset_pose_rad=(math.radians(36.0), 0.0)))
        wait(client, lambda s: abs(s.q_rad[0] - math.radians(36.0)) < 0.02)
        client.drain_events()
        client.send(m.ConfirmCalibration(session_token=TOKEN))
        time.sleep(0.3)
        s = client.latest_state()
        assert s is not None
        assert not s.calibrated
        refused = [e.message for e in client.drain_events() if "calibration refused" in e.message]
        assert refused
        assert "joint 1 reads 36.0 deg" in refused[0]
        # at the reference (within the tolerance) it is confirmed
        client.send(m.InjectFault(reset_pose_rad=(math.radians(5.0), math.radians(-4.0))))
        wait(client, lambda s: abs(s.q_rad[0] - math.radians(5.0)) < 0.02)
        client.send(m.ConfirmCalibration(session_token=TOKEN))
        wait(client, lambda s: s.calibrated)
