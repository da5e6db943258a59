"""Tests of the pure AK-series MIT-mode codec: golden bytes worked out by hand, round trips."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hardware.ak70_10 import (
    CODECS,
    MOTOR_MODELS,
    MalformedFrameError,
    MotorError,
    MotorModel,
    NonFiniteValueError,
    Range,
    SpecialFrame,
    clamp,
    codec,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    float_to_uint,
    motor_model,
    quantum,
    special_frame,
    uint_to_float,
)

AK70 = MOTOR_MODELS["AK70-10"]


def _cmd(
    model: MotorModel = AK70,
    p: float = 0.0,
    v: float = 0.0,
    kp: float = 0.0,
    kd: float = 0.0,
    t: float = 0.0,
) -> bytes:
    enc = encode_command(
        model, p_des_rad=p, v_des_rad_per_s=v, kp_nm_per_rad=kp, kd_nms_per_rad=kd, t_ff_nm=t
    )
    return enc.data


# ---------------------------------------------------------------- tables


def test_model_table_matches_the_doc() -> None:
    expected = {  # name: (p, v, t, kp_max, kd_max, gear)
        "AK70-10": (12.5, 50.0, 25.0, 500.0, 5.0, 10.0),
        "AK80-9": (12.5, 50.0, 18.0, 500.0, 5.0, 9.0),
        "AK10-9": (12.5, 50.0, 65.0, 500.0, 5.0, 9.0),
        "AK60-6": (12.5, 45.0, 15.0, 500.0, 5.0, 6.0),
    }
    assert set(MOTOR_MODELS) == set(expected)
    for name, (p, v, t, kp, kd, gear) in expected.items():
        m = MOTOR_MODELS[name]
        assert m.p_rad == Range(-p, p)
        assert m.v_rad_per_s == Range(-v, v)
        assert m.t_nm == Range(-t, t)
        assert m.kp_nm_per_rad == Range(0.0, kp)
        assert m.kd_nms_per_rad == Range(0.0, kd)
        assert m.gear_ratio == gear


def test_unit_torque_range_is_configurable() -> None:
    m = motor_model("AK70-10", t_max_nm=24.0)
    assert m.t_nm == Range(-24.0, 24.0)
    assert m.p_rad == AK70.p_rad
    # t = 0 at ±24: u = int(24*4095/48) = int(2047.5) = 2047 = 0x7FF, same code as at ±25 ...
    assert _cmd(m)[6:] == bytes([0x07, 0xFF])
    # ... but t = +24 is full scale here (0xFFF) while at ±25 it is int(49*4095/50)=4013=0xFAD.
    assert _cmd(m, t=24.0)[6:] == bytes([0x0F, 0xFF])
    assert _cmd(AK70, t=24.0)[6:] == bytes([0x0F, 0xAD])
    with pytest.raises(KeyError, match="unknown motor model"):
        motor_model("AK99-1")


def test_range_rejects_bad_bounds() -> None:
    with pytest.raises(ValueError, match="min_value < max_value"):
        Range(1.0, 1.0)
    with pytest.raises(ValueError, match="range bounds must be finite"):
        Range(0.0, math.inf)


# ---------------------------------------------------------------- golden command bytes


def test_golden_zero_command() -> None:
    # p = 0 on ±12.5, 16 bit: u = int(12.5*65535/25) = int(32767.5) = 32767 = 0x7FFF
    # v = 0 on ±50, 12 bit:   u = int(50*4095/100)   = int(2047.5)  = 2047  = 0x7FF
    # kp = 0, kd = 0:         u = 0 = 0x000
    # t = 0 on ±25, 12 bit:   u = int(25*4095/50)    = 2047 = 0x7FF
    # bytes: [7F][FF][v11:4=7F][v3:0=F|kp11:8=0 -> F0][00][kd11:4=00][kd3:0=0|t11:8=7 -> 07][FF]
    assert _cmd() == bytes.fromhex("7F FF 7F F0 00 00 07 FF")


def test_golden_extremes() -> None:
    # p = +12.5: u = int(25*65535/25) = 65535 = 0xFFFF;  v = -50: u = 0 = 0x000
    # kp = 500: u = int(500*4095/500) = 4095 = 0xFFF;    kd = 5: u = 4095 = 0xFFF
    # t = -25: u = 0
    # bytes: [FF][FF][00][v3:0=0|kp11:8=F -> 0F][FF][FF][kd3:0=F|t11:8=0 -> F0][00]
    assert _cmd(p=12.5, v=-50.0, kp=500.0, kd=5.0, t=-25.0) == bytes.fromhex(
        "FF FF 00 0F FF FF F0 00"
    )
    # p = -12.5 -> 0x0000; v = +50 -> 0xFFF; kp = kd = 0; t = +25 -> 0xFFF
    # bytes: [00][00][FF][v3:0=F|0 -> F0][00][00][0|F -> 0F][FF]
    assert _cmd(p=-12.5, v=50.0, t=25.0) == bytes.fromhex("00 00 FF F0 00 00 0F FF")


def test_golden_mid_values() -> None:
    # p = 1.0:  u = int(13.5*65535/25) = int(884722.5/25) = int(35388.9) = 35388 = 0x8A3C
    # v = 2.0:  u = int(52*4095/100)   = int(2129.4)  = 2129 = 0x851
    # kp = 100: u = int(100*4095/500)  = 819 = 0x333
    # kd = 1.0: u = int(1*4095/5)      = 819 = 0x333
    # t = -2.0: u = int(23*4095/50)    = int(1883.7)  = 1883 = 0x75B
    # bytes: [8A][3C][85][v3:0=1|kp11:8=3 -> 13][33][33][kd3:0=3|t11:8=7 -> 37][5B]
    assert _cmd(p=1.0, v=2.0, kp=100.0, kd=1.0, t=-2.0) == bytes.fromhex("8A 3C 85 13 33 33 37 5B")


def test_golden_other_model_ranges() -> None:
    # AK60-6, v = 0 on ±45: u = int(45*4095/90) = int(2047.5) = 2047 (same as ±50);
    # v = 45 -> 0xFFF, and t = 15 on ±15 -> 0xFFF
    m = MOTOR_MODELS["AK60-6"]
    assert _cmd(m, v=45.0, t=15.0) == bytes.fromhex("7F FF FF F0 00 00 0F FF")
    # AK10-9, t = 32.5 on ±65: u = int(97.5*4095/130) = int(3071.25) = 3071 = 0xBFF
    assert _cmd(MOTOR_MODELS["AK10-9"], t=32.5)[6:] == bytes([0x0B, 0xFF])


def test_special_frames() -> None:
    assert special_frame(SpecialFrame.ENTER_MOTOR_MODE) == bytes.fromhex("FFFFFFFFFFFFFFFC")
    assert special_frame(SpecialFrame.EXIT_MOTOR_MODE) == bytes.fromhex("FFFFFFFFFFFFFFFD")
    assert special_frame(SpecialFrame.SET_ZERO) == bytes.fromhex("FFFFFFFFFFFFFFFE")
    c = codec("mit_v1")
    for kind in SpecialFrame:
        assert c.classify(kind.data) is kind
        with pytest.raises(MalformedFrameError, match="special frame"):
            c.decode_command(AK70, kind.data)
    assert c.classify(_cmd()) is None


def test_command_can_never_alias_a_special_frame() -> None:
    # p, v, kp, kd at full scale and t = 0xFFE would read as FF FF FF FF FF FF FF FE = set zero.
    # t = 24.97 on ±25: u = int(49.97*4095/50) = int(4092.54) = 4092 = 0xFFC (enter motor mode).
    enc = encode_command(
        AK70,
        p_des_rad=12.5,
        v_des_rad_per_s=50.0,
        kp_nm_per_rad=500.0,
        kd_nms_per_rad=5.0,
        t_ff_nm=24.97,
    )
    assert enc.alias_avoided
    assert enc.data == bytes.fromhex("FF FE FF FF FF FF FF FC")  # p lowered to 0xFFFE
    assert codec().classify(enc.data) is None


# ---------------------------------------------------------------- clamping, NaN


def test_clamps_are_reported() -> None:
    enc = encode_command(
        AK70,
        p_des_rad=100.0,
        v_des_rad_per_s=-1e9,
        kp_nm_per_rad=-1.0,
        kd_nms_per_rad=2.0,
        t_ff_nm=25.0,
    )
    assert enc.clamped == {"p_des_rad", "v_des_rad_per_s", "kp_nm_per_rad"}
    # clamped to p = 12.5 -> FFFF, v = -50 -> 000, kp = 0; kd = 2: int(2*4095/5) = 1638 = 0x666
    # t = 25 -> 0xFFF; bytes [FF][FF][00][0|0 -> 00][00][66][6|F -> 6F][FF]
    assert enc.data == bytes.fromhex("FF FF 00 00 00 66 6F FF")
    assert (
        encode_command(
            AK70,
            p_des_rad=0.0,
            v_des_rad_per_s=0.0,
            kp_nm_per_rad=0.0,
            kd_nms_per_rad=0.0,
            t_ff_nm=0.0,
        ).clamped
        == frozenset()
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(5))
def test_non_finite_is_rejected(bad: float, field: int) -> None:
    values = [0.0] * 5
    values[field] = bad
    with pytest.raises(NonFiniteValueError):
        _cmd(AK70, *values)
    with pytest.raises(
        ValueError, match="non-finite command field"
    ):  # NonFiniteValueError is a ValueError
        _cmd(AK70, *values)


def test_float_to_uint_refuses_out_of_range_and_nan() -> None:
    rng = Range(-1.0, 1.0)
    with pytest.raises(ValueError, match="clamp first"):
        float_to_uint(1.5, rng, 12)
    with pytest.raises(NonFiniteValueError):
        float_to_uint(math.nan, rng, 12)
    with pytest.raises(ValueError, match="does not fit in 12 bits"):
        uint_to_float(4096, rng, 12)


# ---------------------------------------------------------------- replies


def test_decode_reply_dlc6() -> None:
    # [id=1][p=0x8000][v=0x800][t=0x800]; v3:0|t11:8 = 0|8 -> 0x08
    # p = 32768*25/65535 - 12.5 = +0.000190737 rad (zero is not exactly representable)
    # v = 2048*100/4095 - 50 = +0.012210 rad/s;  t = 2048*50/4095 - 25 = +0.006105 N·m
    r = decode_reply(AK70, bytes.fromhex("01 80 00 80 08 00"))
    assert r.motor_id == 1
    assert r.p_rad == pytest.approx(32768 * 25 / 65535 - 12.5)
    assert r.v_rad_per_s == pytest.approx(0.0122100122)
    assert r.tau_nm == pytest.approx(0.0061050061)
    assert r.temperature_c is None
    assert r.error is None


def test_decode_reply_dlc8() -> None:
    # [id=2][p=FFFF -> +12.5][v=000 -> -50][t=FFF -> +25][temp 0x1E = 30 °C][error 2]
    # v11:4 = 00, v3:0|t11:8 = 0|F -> 0F, t7:0 = FF
    r = decode_reply(AK70, bytes.fromhex("02 FF FF 00 0F FF 1E 02"))
    assert (r.motor_id, r.p_rad, r.v_rad_per_s, r.tau_nm) == (2, 12.5, -50.0, 25.0)
    assert r.temperature_c == 30.0
    assert r.error is MotorError.OVER_CURRENT


def test_unknown_error_code_kept_as_int() -> None:
    r = decode_reply(AK70, bytes.fromhex("01 80 00 80 08 00 28 2A"))
    assert r.error == 42
    assert not isinstance(r.error, MotorError)


@pytest.mark.parametrize("length", [0, 1, 5, 7, 9])
def test_malformed_reply_rejected(length: int) -> None:
    with pytest.raises(MalformedFrameError, match="6 or 8 bytes"):
        decode_reply(AK70, bytes(length))


def test_malformed_command_rejected() -> None:
    with pytest.raises(MalformedFrameError, match="8 bytes"):
        decode_command(AK70, bytes(6))


def test_encode_reply_golden_and_arguments() -> None:
    # twin side: p = +12.5 -> FFFF, v = -50 -> 000, t = +25 -> FFF, 30 °C, error 2
    data = encode_reply(
        AK70, motor_id=2, p_rad=12.5, v_rad_per_s=-50.0, tau_nm=25.0, temperature_c=30.0,
        error_code=2,
    )  # fmt: skip
    assert data == bytes.fromhex("02 FF FF 00 0F FF 1E 02")
    assert len(encode_reply(AK70, motor_id=1, p_rad=0.0, v_rad_per_s=0.0, tau_nm=0.0)) == 6
    with pytest.raises(ValueError, match="give both temperature_c and error_code"):
        encode_reply(AK70, motor_id=1, p_rad=0, v_rad_per_s=0, tau_nm=0, temperature_c=20.0)
    with pytest.raises(ValueError, match="motor_id must fit in a byte"):
        encode_reply(AK70, motor_id=300, p_rad=0, v_rad_per_s=0, tau_nm=0)


def test_codec_registry() -> None:
    assert "mit_v1" in CODECS
    with pytest.raises(KeyError, match="unknown codec variant"):
        codec("mit_v9")


# ---------------------------------------------------------------- properties

_models = st.sampled_from(sorted(MOTOR_MODELS.values(), key=lambda m: m.name))


@st.composite
def _in_range(draw: st.DrawFn, rng: Range) -> float:
    return draw(st.floats(rng.min_value, rng.max_value, allow_nan=False))


@given(model=_models, data=st.data())
def test_command_round_trip_within_one_quantum(model: MotorModel, data: st.DataObject) -> None:
    p = data.draw(_in_range(model.p_rad))
    v = data.draw(_in_range(model.v_rad_per_s))
    kp = data.draw(_in_range(model.kp_nm_per_rad))
    kd = data.draw(_in_range(model.kd_nms_per_rad))
    t = data.draw(_in_range(model.t_nm))
    enc = encode_command(
        model, p_des_rad=p, v_des_rad_per_s=v, kp_nm_per_rad=kp, kd_nms_per_rad=kd, t_ff_nm=t
    )
    assert enc.clamped == frozenset()
    back = decode_command(model, enc.data)
    q_p = quantum(model.p_rad, 16) * (2 if enc.alias_avoided else 1)
    eps = 1e-9
    # int() truncates: the decoded value is at or below the input, by less than one quantum
    assert p - q_p - eps <= back.p_des_rad <= p + eps
    for x, y, rng in (
        (v, back.v_des_rad_per_s, model.v_rad_per_s),
        (kp, back.kp_nm_per_rad, model.kp_nm_per_rad),
        (kd, back.kd_nms_per_rad, model.kd_nms_per_rad),
        (t, back.t_ff_nm, model.t_nm),
    ):
        assert x - quantum(rng, 12) - eps <= y <= x + eps


@given(model=_models, data=st.data())
def test_reply_round_trip_within_one_quantum(model: MotorModel, data: st.DataObject) -> None:
    p = data.draw(_in_range(model.p_rad))
    v = data.draw(_in_range(model.v_rad_per_s))
    t = data.draw(_in_range(model.t_nm))
    temp = data.draw(st.integers(0, 255))
    err = data.draw(st.integers(0, 255))
    motor_id = data.draw(st.integers(0, 255))
    r = decode_reply(
        model,
        encode_reply(
            model, motor_id=motor_id, p_rad=p, v_rad_per_s=v, tau_nm=t,
            temperature_c=float(temp), error_code=err,
        ),
    )  # fmt: skip
    assert r.motor_id == motor_id
    assert abs(r.p_rad - p) <= quantum(model.p_rad, 16) + 1e-9
    assert abs(r.v_rad_per_s - v) <= quantum(model.v_rad_per_s, 12) + 1e-9
    assert abs(r.tau_nm - t) <= quantum(model.t_nm, 12) + 1e-9
    assert r.temperature_c == temp
    assert int(r.error or 0) == err


@given(
    model=_models,
    values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=5, max_size=5),
)
def test_any_finite_command_encodes_inside_the_ranges(
    model: MotorModel, values: list[float]
) -> None:
    p, v, kp, kd, t = values
    enc = encode_command(
        model, p_des_rad=p, v_des_rad_per_s=v, kp_nm_per_rad=kp, kd_nms_per_rad=kd, t_ff_nm=t
    )
    back = decode_command(model, enc.data)
    for name, x, y, rng in (
        ("p_des_rad", p, back.p_des_rad, model.p_rad),
        ("v_des_rad_per_s", v, back.v_des_rad_per_s, model.v_rad_per_s),
        ("kp_nm_per_rad", kp, back.kp_nm_per_rad, model.kp_nm_per_rad),
        ("kd_nms_per_rad", kd, back.kd_nms_per_rad, model.kd_nms_per_rad),
        ("t_ff_nm", t, back.t_ff_nm, model.t_nm),
    ):
        assert rng.contains(y)
        assert (name in enc.clamped) == (not rng.contains(x))


@given(data=st.binary(min_size=8, max_size=8))
def test_any_8_byte_reply_decodes_inside_the_ranges(data: bytes) -> None:
    r = decode_reply(AK70, data)
    assert AK70.p_rad.contains(r.p_rad)
    assert AK70.v_rad_per_s.contains(r.v_rad_per_s)
    assert AK70.t_nm.contains(r.tau_nm)


@given(
    model=_models,
    values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=5, max_size=5),
)
def test_codec_scales_exactly_as_the_scaling_functions(
    model: MotorModel, values: list[float]
) -> None:
    """The codec's per-frame arithmetic is ``clamp`` + ``float_to_uint`` / ``uint_to_float``,
    code for code and bit for bit, in commands and replies."""
    fields = [
        (model.p_rad, 16),
        (model.v_rad_per_s, 12),
        (model.kp_nm_per_rad, 12),
        (model.kd_nms_per_rad, 12),
        (model.t_nm, 12),
    ]  # frame order
    p, v, kp, kd, t = (
        float_to_uint(clamp(x, rng)[0], rng, n) for x, (rng, n) in zip(values, fields, strict=True)
    )
    enc = encode_command(
        model,
        p_des_rad=values[0],
        v_des_rad_per_s=values[1],
        kp_nm_per_rad=values[2],
        kd_nms_per_rad=values[3],
        t_ff_nm=values[4],
    )
    if enc.alias_avoided:
        p -= 1
    assert enc.data == bytes(
        [p >> 8, p & 255, v >> 4, (v & 15) << 4 | kp >> 8, kp & 255, kd >> 4,
         (kd & 15) << 4 | t >> 8, t & 255]
    )  # fmt: skip
    back = decode_command(model, enc.data)
    decoded = (back.p_des_rad, back.v_des_rad_per_s, back.kp_nm_per_rad, back.kd_nms_per_rad)
    for y, u, (rng, n) in zip((*decoded, back.t_ff_nm), (p, v, kp, kd, t), fields, strict=True):
        assert y == uint_to_float(u, rng, n)
    reply = encode_reply(
        model, motor_id=3, p_rad=values[0], v_rad_per_s=values[1], tau_nm=values[4]
    )
    rp, rv, rt = (float_to_uint(clamp(values[i], fields[i][0])[0], *fields[i]) for i in (0, 1, 4))
    assert reply == bytes([3, rp >> 8, rp & 255, rv >> 4, (rv & 15) << 4 | rt >> 8, rt & 255])
    r = decode_reply(model, reply)
    assert (r.p_rad, r.v_rad_per_s, r.tau_nm) == (
        uint_to_float(rp, model.p_rad, 16),
        uint_to_float(rv, model.v_rad_per_s, 12),
        uint_to_float(rt, model.t_nm, 12),
    )
