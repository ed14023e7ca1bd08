"""Codec: every frame round-trips; every bad frame is rejected with its reason."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orion_daemon.can.codec import INPUT_BITS, ROLE_SIGNALS, Codec, CounterCheck, Reason, Rejected
from orion_daemon.can.crc import crc8, crc8_j1850
from orion_daemon.can.signals import frame_signals
from orion_daemon.config.load import load_config
from orion_daemon.config.model import FrameNames
from orion_daemon.core.records import (
    ArmFeedbackAux,
    ArmFeedbackHalf,
    CommandAux,
    CommandHalf,
    InputsRecord,
    MarginRecord,
    MasterArmHalf,
    MasterAux,
    NavSample,
    StatusRecord,
)

HW = Path(__file__).resolve().parents[1] / "hwconfig"
CODEC = Codec.from_config(load_config(HW / "orion7p.yaml"))


def test_crc8_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    # The ID is part of the CRC: the same payload on another ID fails.
    assert crc8(0x100, b"\x00" * 7) != crc8(0x101, b"\x00" * 7)


def _scaled(factor: float) -> Callable[[int], float]:
    def scale(n: int) -> float:
        return n * factor

    return scale


def _values(role: str) -> st.SearchStrategy[list[float]]:
    spec = CODEC.specs[role]
    parts = []
    for sig, (lo, hi), k in zip(spec.signals, spec.ranges, spec.to_si, strict=True):
        s = spec.message.get_signal_by_name(sig)
        step = float(s.scale)
        # Integer multiples of the signal step inside its range: exactly representable.
        n_lo, n_hi = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
        parts.append(st.integers(n_lo, n_hi).map(_scaled(step * k)))
    return st.tuples(*parts).map(list)


@pytest.mark.parametrize("role", sorted(ROLE_SIGNALS))
@settings(max_examples=60, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_every_frame_round_trips(role: str, data: st.DataObject, counter: int) -> None:
    values = data.draw(_values(role))
    frame_id, payload = CODEC.encode(role, values, counter)
    assert len(payload) == 8
    assert payload[7] == crc8(frame_id, payload[:7])
    rec = CODEC.decode(frame_id, payload, 1.5)
    assert not isinstance(rec, Rejected), rec
    got = _flatten(rec)
    assert got == pytest.approx(values, abs=1e-9, rel=1e-9)
    assert rec.t == 1.5


def _flatten(rec: object) -> list[float]:
    match rec:
        case MasterArmHalf(q=q) | ArmFeedbackHalf(q=q):
            return list(q)
        case MasterAux(jaw=j, comp_request=c, deadman=d):
            return [j, float(c), float(d)]
        case ArmFeedbackAux(jaw=j, arm_fault=f):
            return [j, float(f)]
        case CommandHalf(q=q, mode=m):
            return [*q, float(m)]
        case CommandAux(jaw=j, mode=m):
            return [j, float(m)]
        case NavSample(values=v):
            return list(v)
        case StatusRecord() as s:
            return [s.mode, s.faults, s.age_master, s.age_feedback, s.age_nav, s.rejects]
        case MarginRecord() as m:
            return [*m.margin_m, *m.correction_m, float(m.closest)]
        case InputsRecord(missing=missing):
            return [float(role in missing) for role, _ in INPUT_BITS]
    raise AssertionError(rec)


def test_attitude_is_radians_on_the_record_side() -> None:
    fid, payload = CODEC.encode("nav_attitude", [math.radians(2.5), 0.0, math.radians(359.0)], 0)
    rec = CODEC.decode(fid, payload, 0.0)
    assert isinstance(rec, NavSample)
    assert rec.axes == (3, 4, 5)
    assert rec.values[0] == pytest.approx(math.radians(2.5), abs=math.radians(0.005))
    assert rec.values[2] == pytest.approx(math.radians(359.0), abs=math.radians(0.005))


def test_resolution_meets_the_frame_spec() -> None:
    for role in ("master_a", "master_b", "command_a", "feedback_b"):
        spec = CODEC.specs[role]
        for sig in spec.signals[:3]:
            assert spec.message.get_signal_by_name(sig).scale <= 0.0002
    for role in ("nav_pos_xy", "nav_pos_z"):
        spec = CODEC.specs[role]
        for sig, (lo, hi) in zip(spec.signals, spec.ranges, strict=True):
            assert spec.message.get_signal_by_name(sig).scale <= 0.001
            assert lo <= -10_000
            assert hi >= 10_000
    for sig in CODEC.specs["nav_attitude"].signals:
        assert CODEC.specs["nav_attitude"].message.get_signal_by_name(sig).scale <= 0.01


def test_wrong_length_crc_and_unknown_id() -> None:
    fid, payload = CODEC.encode("master_a", [0.1, 0.2, 0.3], 1)
    assert CODEC.decode(0x7AB, payload, 0).reason == Reason.UNKNOWN_ID  # type: ignore[union-attr]
    assert CODEC.decode(fid, payload[:7], 0).reason == Reason.BAD_LENGTH  # type: ignore[union-attr]
    for bit in range(64):  # every single-bit error is caught
        bad = bytearray(payload)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert CODEC.decode(fid, bad, 0).reason == Reason.BAD_CRC  # type: ignore[union-attr]


def test_not_finite_is_rejected(tmp_path: Path) -> None:
    """A DBC may carry IEEE floats (e.g. a DVL gateway); NaN must never pass."""
    dbc = tmp_path / "float.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: NAV DAEMON\n\n'
        "BO_ 515 NAV_VELOCITY: 8 NAV\n"
        ' SG_ VelX : 0|32@1- (1,0) [-10|10] "m/s" DAEMON\n'
        ' SG_ VelY : 32|8@1- (0.1,0) [-10|10] "m/s" DAEMON\n'
        ' SG_ VelZ : 40|8@1- (0.1,0) [-10|10] "m/s" DAEMON\n'
        ' SG_ Counter : 48|4@1+ (1,0) [0|15] "" DAEMON\n'
        ' SG_ CRC : 56|8@1+ (1,0) [0|255] "" DAEMON\n\n'
        "SIG_VALTYPE_ 515 VelX : 1;\n"
    )
    codec = Codec.from_dbc(dbc, {"nav_velocity": FrameNames().nav_velocity})
    payload = bytearray(struct_nan() + b"\x00\x00\x00\x00")
    payload[7] = crc8(515, payload[:7])
    assert codec.decode(515, payload, 0).reason == Reason.NOT_FINITE  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="non-finite"):
        CODEC.encode("command_a", [math.nan, 0.0, 0.0, 0.0], 0)


def struct_nan() -> bytes:
    import struct

    return struct.pack("<f", math.nan)


def test_counter_check_repeat_skip_resync() -> None:
    cc = CounterCheck({0x110: 0.1})
    assert cc.check(0x110, 5, 0.00) is None
    assert cc.check(0x110, 6, 0.01) is None
    assert cc.check(0x110, 6, 0.02) == Reason.COUNTER_REPEAT
    assert cc.check(0x110, 9, 0.03) == Reason.COUNTER_SKIP
    assert cc.check(0x110, 10, 0.04) is None  # resynchronised on 9
    assert cc.check(0x110, 11, 0.05) is None
    assert cc.check(0x110, 15, 0.06) == Reason.COUNTER_SKIP
    assert cc.check(0x110, 0, 0.07) is None  # wraps 15 -> 0
    assert cc.check(0x110, 7, 0.50) is None  # after a silence longer than resync: any counter


def test_counter_check_a_stuck_sender_is_rejected_for_ever() -> None:
    """Repeats keep the silence clock running: no resync window ever opens for them."""
    cc = CounterCheck({0x110: 0.1})
    assert cc.check(0x110, 3, 0.0) is None
    repeats = [cc.check(0x110, 3, 0.01 * k) for k in range(1, 301)]  # 3 s at 100 Hz
    assert repeats == [Reason.COUNTER_REPEAT] * 300
    # The sender comes back counting: accepted at once, no silence needed.
    assert cc.check(0x110, 4, 3.02) is None


def test_counter_check_skips_keep_the_silence_clock_running() -> None:
    cc = CounterCheck({0x110: 0.1})
    assert cc.check(0x110, 0, 0.0) is None
    # Garbage counters every 10 ms: each is a skip (it resynchronises) or a repeat, never
    # a resync after the window, since frames keep arriving.
    results = [cc.check(0x110, (5 * k) % 16, 0.01 * k) for k in range(1, 100)]
    assert None not in results


def test_encode_clamps_into_dbc_range() -> None:
    fid, payload = CODEC.encode("command_a", [5.0, 0.0, 0.0, 0.0], 0)
    rec = CODEC.decode(fid, payload, 0)
    assert isinstance(rec, CommandHalf)
    assert rec.q[0] == pytest.approx(1.2, abs=1e-4)


@pytest.mark.parametrize("role", sorted(ROLE_SIGNALS))
@settings(max_examples=80, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_fast_layout_decodes_exactly_like_cantools(role: str, payload: bytes) -> None:
    spec = CODEC.specs[role]
    assert spec.layout is not None, "the shipped DBC should take the fast path"
    want = spec.message.decode(payload, decode_choices=False, scaling=True)
    assert spec.layout.decode(payload) == want


@pytest.mark.parametrize("role", sorted(ROLE_SIGNALS))
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_fast_layout_encodes_exactly_like_cantools(role: str, data: st.DataObject) -> None:
    spec = CODEC.specs[role]
    assert spec.layout is not None
    values: dict[str, float | int] = {}
    for sig in spec.message.signals:
        lo = sig.minimum if sig.minimum is not None else 0
        hi = sig.maximum if sig.maximum is not None else 0
        values[sig.name] = data.draw(st.floats(lo, hi, allow_nan=False))
    want = spec.message.encode(values, scaling=True, strict=False)
    assert bytes(spec.layout.encode(values, spec.length)) == want


def test_signals_for_viewers_show_what_is_on_the_wire() -> None:
    fid, data = CODEC.encode("nav_attitude", [0.1, -0.2, 3.0], 7)
    got = frame_signals(CODEC, fid, data)
    assert got is not None
    assert (got.name, got.role, got.crc_ok) == ("NAV_ATTITUDE", "nav_attitude", True)
    assert got.values["Counter"] == 7
    assert set(got.values) == {s.name for s in CODEC.by_id[fid].message.signals}
    # a broken CRC still decodes (a viewer shows it), flagged
    bad = frame_signals(CODEC, fid, data[:7] + bytes([data[7] ^ 1]))
    assert bad is not None
    assert not bad.crc_ok
    assert bad.values == got.values | {"CRC": float(data[7] ^ 1)}
    # too short for cantools: no signals, not ok; an ID the DBC does not bind: None
    short = frame_signals(CODEC, fid, data[:2])
    assert short is not None
    assert (short.values, short.crc_ok) == ({}, False)
    assert frame_signals(CODEC, 0x7FF, data) is None
