"""The mapper's model of the wire is the codec's arithmetic, and its prediction is the rig's."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.stiffness import (
    Method,
    damping_from_stiffness,
    joint_stiffness,
    stiffness_from_ellipse,
)
from backend.stiffness.command_path import command_path_accuracy, directions
from backend.stiffness.hybrid import hybrid_command, hybrid_command_pair
from backend.stiffness.wire import (
    DEFAULT_GRID,
    VERNIER_TOLERANCE,
    CommandGrid,
    vernier_friendly_kd,
    vernier_gap,
)
from hardware.ak70_10 import decode_command, decode_reply, encode_command, encode_reply, motor_model
from hardware.arm import DEFAULT_GEOMETRY as G

MODEL = motor_model("AK70-10")
wide = st.floats(-60.0, 60.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(wide, wide, st.floats(-10.0, 600.0), st.floats(-1.0, 6.0), wide)
def test_command_quantisation_is_the_codecs(
    p: float, v: float, kp: float, kd: float, t: float
) -> None:
    p = p / 4.0  # the position range is +-12.5 rad
    got = decode_command(
        MODEL,
        encode_command(
            MODEL, p_des_rad=p, v_des_rad_per_s=v, kp_nm_per_rad=kp, kd_nms_per_rad=kd, t_ff_nm=t
        ).data,
    )
    g = DEFAULT_GRID
    assert g.command_q_rad(np.array([p, p]))[0] == got.p_des_rad
    assert g.command_kp(kp) == got.kp_nm_per_rad
    assert g.command_kd(kd) == got.kd_nms_per_rad
    assert g.command_tau_ff_nm(np.array([t, t]))[0] == got.t_ff_nm
    rendered = g.firmware_torque_nm(
        np.array([0.1, 0.1]),
        q_des_rad=np.array([p, p]),
        kp_nm_per_rad=kp,
        kd_nms_per_rad=kd,
        tau_ff_nm=t,
        qd_des_rad_per_s=v,
    )[0]
    twin = got.kp_nm_per_rad * (got.p_des_rad - 0.1) + got.kd_nms_per_rad * got.v_des_rad_per_s
    assert rendered == pytest.approx(min(max(twin + got.t_ff_nm, -25.0), 25.0), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-30.0, 30.0), st.sampled_from([1, -1]), st.floats(-1, 1))
def test_reply_quantisation_is_the_codecs(q: float, tau: float, sign: int, offset: float) -> None:
    g = CommandGrid(signs=(sign, sign), offsets_rad=(offset, offset))
    p_motor = sign * (q - offset)
    reply = decode_reply(
        MODEL, encode_reply(MODEL, motor_id=1, p_rad=p_motor, v_rad_per_s=0.0, tau_nm=sign * tau)
    )
    assert g.reply_q_rad(np.array([q, q]))[0] == sign * reply.p_rad + offset
    assert g.reply_tau_nm(np.array([tau, tau]))[0] == sign * reply.tau_nm
    # the truncated reply stands for a cell [q^, q^ + dp) on the motor side; its middle:
    mid = g.reply_cell_centre_rad(g.reply_q_rad(np.array([q, q])))[0]
    assert abs(mid - q) <= 0.5 * g.p_quantum_rad + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0), st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_vernier_scalar_path_equals_the_vectorised_one_and_decodes_exactly(
    o1: float, o2: float, kd1: float, kd2: float
) -> None:
    g = DEFAULT_GRID
    v, t = g.vernier(np.array([o1, o2]), np.array([kd1, kd2]))
    (v1, v2), (t1, t2) = g.vernier_pair((o1, o2), (kd1, kd2))
    assert (v1, v2, t1, t2) == (v[0], v[1], t[0], t[1])
    # what the firmware decodes from the sent values renders the offset to within half a code,
    # and to within the vernier's gap for this Kd (its steps and the torque code's)
    kd_hat = g.command_kd(np.array([kd1, kd2]))
    got = kd_hat * _decoded_v(np.array([v1, v2])) + g.command_tau_ff_nm(np.array([t1, t2]))
    err = np.abs(got - np.array([o1, o2]))
    assert np.all(err <= 0.5 * g.t_quantum_nm + 1e-9)
    for e, kd in zip(err, (kd1, kd2), strict=True):
        assert e <= vernier_gap(g, kd) + VERNIER_TOLERANCE * g.t_quantum_nm + 1e-9


@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 4.9))
def test_a_vernier_friendly_kd_is_close_and_leaves_a_small_gap(kd: float) -> None:
    g = DEFAULT_GRID
    (friendly, _) = vernier_friendly_kd(g, np.array([kd, kd]))
    assert abs(friendly - kd) <= 41 * g.model.kd_nms_per_rad.span / 4095
    assert vernier_gap(g, friendly) <= max(0.05 * g.t_quantum_nm, vernier_gap(g, kd))


def _decoded_v(v: np.ndarray) -> np.ndarray:
    return np.array(
        [
            decode_command(
                MODEL,
                encode_command(
                    MODEL,
                    p_des_rad=0,
                    v_des_rad_per_s=x,
                    kp_nm_per_rad=0,
                    kd_nms_per_rad=0,
                    t_ff_nm=0,
                ).data,
            ).v_des_rad_per_s
            for x in v
        ]
    )


def test_the_control_loops_hybrid_path_equals_the_mappers() -> None:
    rng = np.random.default_rng(3)
    g = DEFAULT_GRID
    for _ in range(50):
        q0 = rng.uniform(-0.3, 1.2, 2)
        k = stiffness_from_ellipse(
            rng.uniform(500, 3000), rng.uniform(200, 500), rng.uniform(-1, 1)
        )
        kp, kd = rng.uniform(5, 300, 2), rng.uniform(0, 4, 2)
        q = g.reply_q_rad(q0 + rng.normal(0, 0.05, 2))
        vec = hybrid_command(G, g, k, q0, kp, kd, q)
        pair = hybrid_command_pair(
            G, g, k, q0, (g.command_kp(kp), g.command_q_rad(q0)), (kd[0], kd[1]), (q[0], q[1])
        )
        assert pair == ((vec[0][0], vec[0][1]), (vec[1][0], vec[1][1]))


@pytest.mark.parametrize("method", [Method.HYBRID, Method.PAPER])
def test_the_prediction_is_what_the_simulated_rig_measures(method: Method) -> None:
    """Through the real driver, codec, firmware twins and plant (benchmarks/mapper_sim_rig)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
    from mapper_sim_rig import measure_directional_k, prescription_of

    q0 = np.radians([40.0, 10.0])
    k = stiffness_from_ellipse(2000.0, 600.0, 0.4)
    kp = joint_stiffness(G, q0, k, np.array([0.0, 0.03]), method).k_theta_nm_per_rad
    kd = damping_from_stiffness(kp)
    acc = command_path_accuracy(G, DEFAULT_GRID, method, k, q0, kp, kd, (0.002,))
    i = 19
    u = directions(48)[i]
    (measured,) = measure_directional_k(prescription_of(q0, k, kp, kd, method), u, (0.002,))
    predicted = float(acc.amplitudes[0].k_directional_n_per_m[i])
    designated = float(acc.amplitudes[0].k_designated_n_per_m[i])
    assert measured == pytest.approx(predicted, rel=2e-3)
    # and the difference it predicts is real: the measurement is not the designated value
    assert abs(predicted - designated) > 5 * abs(measured - predicted)
    assert math.isfinite(measured)
