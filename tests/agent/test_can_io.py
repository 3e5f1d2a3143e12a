"""The DBC codec on real python-can buses, and quantize() against the real codec."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon.agent.can_guard import FrameGuard
from platoon.agent.can_io import (
    ACCEL,
    BRAKE_CMD,
    GNSS,
    LANE_LEFT_A,
    LANE_LEFT_B,
    LANE_RIGHT_A,
    LANE_RIGHT_B,
    RADAR_FIRST,
    STEERING_REPORT,
    THROTTLE_CMD,
    Codec,
    layout,
    open_bus,
    parse_can_spec,
    quantize,
)
from platoon.agent.inputs import Sensors, decode_frame
from platoon.errors import ConfigError

CASES = [
    (STEERING_REPORT, "SPEED", -10.0, 700.0),
    (ACCEL, "ACCEL_X", -400.0, 400.0),
    (RADAR_FIRST, "TRACK_RANGE", -1.0, 250.0),
    (RADAR_FIRST, "TRACK_RANGE_RATE", -90.0, 90.0),
    (RADAR_FIRST, "TRACK_ANGLE", -60.0, 60.0),
    (THROTTLE_CMD, "PCMD", -0.5, 1.5),
    (BRAKE_CMD, "PCMD", -1.0, 70.0),
    (GNSS, "POS_X", -1e6, 1e6),
    (0x766, "C2", -0.05, 0.05),
    (0x767, "C1", -40.0, 40.0),
]


@settings(max_examples=400, deadline=None)
@given(case=st.sampled_from(CASES), u=st.floats(0.0, 1.0))
def test_quantize_equals_a_trip_through_the_codec(case, u: float) -> None:  # type: ignore[no-untyped-def]
    frame_id, signal, lo, hi = case
    value = lo + (hi - lo) * u
    codec = Codec()
    decoded = codec.decode(frame_id, codec.encode(frame_id, {signal: value}))
    assert decoded is not None
    assert decoded[signal] == quantize(frame_id, signal, value)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fast_codec_equals_cantools(data) -> None:  # type: ignore[no-untyped-def]
    """Every frame of the DBC (Intel and Motorola): the fast packer's bytes and values are
    cantools' own."""
    codec = Codec()
    fid = data.draw(st.sampled_from(sorted(codec._fast)))  # type: ignore[attr-defined]
    msg = layout().get_message_by_frame_id(fid)
    values = {}
    for sig in msg.signals:
        lo = sig.minimum if sig.minimum is not None else -1e6
        hi = sig.maximum if sig.maximum is not None else 1e6
        values[sig.name] = data.draw(st.floats(lo - abs(lo) * 0.1 - 1, hi + abs(hi) * 0.1 + 1))
    fast = codec.encode(fid, values)
    slow = codec.encode_slow(fid, values)
    assert fast == slow
    assert codec.decode(fid, fast) == codec.decode_slow(fid, slow)


def _frame_and_some_signals(data):  # type: ignore[no-untyped-def]
    """A frame of the DBC and up to six of its signals' names, in a drawn order."""
    msg = data.draw(st.sampled_from(layout().messages))
    names = data.draw(
        st.lists(st.sampled_from([s.name for s in msg.signals]), unique=True, max_size=6)
    )
    return msg, names


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_packer_equals_encode(data) -> None:  # type: ignore[no-untyped-def]
    """A packer of some of a frame's signals: encode's bytes, the others at 0."""
    codec = Codec()
    msg, names = _frame_and_some_signals(data)
    values = [data.draw(st.floats(-1e4, 1e4)) for _ in names]
    expected = codec.encode(msg.frame_id, dict(zip(names, values, strict=True)))
    assert codec.packer(msg.frame_id, *names)(*values) == expected


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_unpacker_equals_decode(data) -> None:  # type: ignore[no-untyped-def]
    codec = Codec()
    msg, names = _frame_and_some_signals(data)
    raw = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    decoded = codec.decode(msg.frame_id, raw)
    assert decoded is not None
    assert codec.unpacker(msg.frame_id, *names)(raw) == tuple(decoded[n] for n in names)
    assert codec.unpacker(msg.frame_id, *names)(raw[:-1]) is None


def test_every_frame_takes_the_fast_path() -> None:
    codec = Codec()
    assert set(codec._fast) == {m.frame_id for m in layout().messages}  # type: ignore[attr-defined]


def test_layout_has_the_frames() -> None:
    db = layout()
    ids = {m.frame_id for m in db.messages}
    assert {0x060, 0x061, 0x062, 0x063, 0x065, 0x06B, 0x06C, 0x0F0, 0x7F0} <= ids
    assert all(0x500 + k in ids for k in range(64))
    assert {0x766, 0x767, 0x768, 0x769} <= ids
    esr = db.get_message_by_frame_id(0x500)
    assert esr.get_signal_by_name("TRACK_RANGE").scale == 0.1
    assert esr.get_signal_by_name("TRACK_RANGE").byte_order == "big_endian"


def test_frames_cross_a_real_virtual_bus() -> None:
    codec = Codec()
    with (
        can.Bus(interface="virtual", channel="platoon-test-1") as a,
        can.Bus(interface="virtual", channel="platoon-test-1") as b,
    ):
        a.send(codec.frame(THROTTLE_CMD, {"PCMD": 0.25, "CMD_TYPE": 1, "EN": 1, "COUNT": 7}))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == THROTTLE_CMD
        got = codec.decode(msg.arbitration_id, bytes(msg.data))
        assert got is not None and got["COUNT"] == 7 and got["EN"] == 1
        assert got["PCMD"] == pytest.approx(0.25, abs=1 / 65535)


def test_bus_spec_errors() -> None:
    assert parse_can_spec("socketcan:can0") == ("socketcan", "can0")
    for bad in ("can0", ":x", "socketcan:"):
        with pytest.raises(ConfigError):
            parse_can_spec(bad)
    with pytest.raises(ConfigError):
        open_bus("nosuchinterface:x")


# -- radar and camera frames against bytes computed by hand from the DBC ------------------------
# ESR track (0x500, Motorola, "@0"): a signal's DBC start bit is its MSB, bit (start % 8) of
# byte start // 8. Read the 8 bytes as one big-endian integer (byte 0 most significant): bit b
# of byte n is bit (7 - n) * 8 + b of it, so the MSB sits there and the LSB length - 1 below.
# (name: DBC start|length, scale) -> LSB in the integer, worked out by hand:
ESR_LSB = {
    "TRACK_LAT_RATE": 58,  # 7|6 (0.25): byte 0 bit 7 -> 63, 6 bits -> 58
    "TRACK_GROUPING_CHANGED": 57,  # 1|1: byte 0 bit 1
    "TRACK_ONCOMING": 56,  # 0|1: byte 0 bit 0
    "TRACK_STATUS": 53,  # 15|3: byte 1 bit 7 -> 55, 3 bits -> 53
    "TRACK_ANGLE": 43,  # 12|10 (0.1): byte 1 bit 4 -> 52, 10 bits -> 43
    "TRACK_RANGE": 32,  # 18|11 (0.1): byte 2 bit 2 -> 42, 11 bits -> 32
    "TRACK_BRIDGE_OBJECT": 31,  # 39|1: byte 4 bit 7
    "TRACK_ROLLING_COUNT": 30,  # 38|1: byte 4 bit 6
    "TRACK_WIDTH": 26,  # 37|4 (0.5): byte 4 bit 5 -> 29, 4 bits -> 26
    "TRACK_RANGE_ACCEL": 16,  # 33|10 (0.05): byte 4 bit 1 -> 25, 10 bits -> 16
    "TRACK_MED_RANGE_MODE": 14,  # 55|2: byte 6 bit 7 -> 15, 2 bits -> 14
    "TRACK_RANGE_RATE": 0,  # 53|14 (0.01): byte 6 bit 5 -> 13, 14 bits -> 0
}


def _twos(raw: int, bits: int) -> int:
    return raw & ((1 << bits) - 1)


def test_radar_track_frame_against_bytes_by_hand() -> None:
    values = {
        "TRACK_STATUS": 3, "TRACK_RANGE": 57.3, "TRACK_ANGLE": -2.7, "TRACK_RANGE_RATE": -1.23,
        "TRACK_RANGE_ACCEL": 0.35, "TRACK_WIDTH": 2.0, "TRACK_ROLLING_COUNT": 1,
        "TRACK_LAT_RATE": -0.5,
    }  # fmt: skip
    raw = {  # value / scale, negatives in two's complement of the signal's width
        "TRACK_STATUS": 3, "TRACK_RANGE": 573, "TRACK_ANGLE": _twos(-27, 10),
        "TRACK_RANGE_RATE": _twos(-123, 14), "TRACK_RANGE_ACCEL": 7, "TRACK_WIDTH": 4,
        "TRACK_ROLLING_COUNT": 1, "TRACK_LAT_RATE": _twos(-2, 6),
    }  # fmt: skip
    by_hand = sum(r << ESR_LSB[name] for name, r in raw.items()).to_bytes(8, "big")
    codec = Codec()
    for fid in (RADAR_FIRST, RADAR_FIRST + 17, RADAR_FIRST + 63):
        assert codec.encode(fid, values) == by_hand, by_hand.hex()
        assert codec.encode_slow(fid, values) == by_hand  # cantools
        decoded = codec.decode(fid, by_hand)
        assert decoded is not None
        for name, v in values.items():
            assert decoded[name] == pytest.approx(v, abs=1e-9), name
    # The simulator's packer (the frames it sends) and the agent's decoding of them.
    pack = codec.packer(RADAR_FIRST, "TRACK_STATUS", "TRACK_RANGE", "TRACK_ANGLE",
                        "TRACK_RANGE_RATE", "TRACK_RANGE_ACCEL", "TRACK_WIDTH",
                        "TRACK_ROLLING_COUNT", "TRACK_LAT_RATE")  # fmt: skip
    assert pack(*values.values()) == by_hand
    s = Sensors()
    decode_frame(FrameGuard(codec), s, RADAR_FIRST + 17, by_hand, 0.0)
    tr = s.tracks[RADAR_FIRST + 17]
    assert (tr.slot, tr.status) == (17, 3)
    assert (tr.range_m, tr.angle_deg, tr.range_rate_mps) == pytest.approx((57.3, -2.7, -1.23))


def test_lane_frames_against_bytes_by_hand() -> None:
    """Mobileye-like lanes (Intel, "@1": the start bit is the LSB of the little-endian frame
    integer). facts.md's definitions: C0 s16 / 256 m; C2 (raw - 0x7FFF) / 1024 / 1000;
    C3 (raw - 0x7FFF) / 2^28; C1 raw / 1024 - 31.999 rad (the DBC's offset is 0x7FFF / 1024);
    view range / 256 m. Part A: LANE_TYPE 0|4, QUALITY 4|2, C0 8|16, C2 24|16, C3 40|16;
    part B: C1 0|16, VIEW_RANGE 16|15."""
    codec = Codec()
    guard = FrameGuard(codec)
    s = Sensors()
    lines = {  # side: (type, quality, C0, C1, C2, C3, view range)
        "left": (1, 3, 1.75, 0.0123, 0.002, -1.0e-6, 80.5),
        "right": (1, 2, -1.82, -0.004, -0.0005, 2.5e-7, 64.25),
    }
    frames = {"left": (LANE_LEFT_A, LANE_LEFT_B), "right": (LANE_RIGHT_A, LANE_RIGHT_B)}
    for side, (typ, quality, c0, c1, c2, c3, view) in lines.items():
        raw_c0 = _twos(round(c0 * 256), 16)
        raw_c2 = round(c2 * 1024 * 1000) + 0x7FFF
        raw_c3 = round(c3 * 2**28) + 0x7FFF
        raw_c1 = round(c1 * 1024) + 0x7FFF
        raw_view = round(view * 256)
        a = (typ | quality << 4 | raw_c0 << 8 | raw_c2 << 24 | raw_c3 << 40).to_bytes(8, "little")
        b = (raw_c1 | raw_view << 16).to_bytes(8, "little")
        fa, fb = frames[side]
        va = {"LANE_TYPE": typ, "QUALITY": quality, "C0": c0, "C2": c2, "C3": c3}
        vb = {"C1": c1, "VIEW_RANGE": view}
        assert codec.encode(fa, va) == a == codec.encode_slow(fa, va), side
        assert codec.encode(fb, vb) == b == codec.encode_slow(fb, vb), side
        assert (
            codec.packer(LANE_LEFT_A, "LANE_TYPE", "QUALITY", "C0", "C2", "C3")(
                typ, quality, c0, c2, c3
            )
            == a
        )  # the simulator's packer: one layout for both sides
        assert decode_frame(guard, s, fa, a, 0.0) is None
        assert decode_frame(guard, s, fb, b, 0.0) is None
    assert s.lanes is not None
    for line, (_, quality, c0, c1, c2, c3, view) in zip(s.lanes, lines.values(), strict=True):
        assert line.quality == quality
        # back within half a step of each signal's scale
        assert line.c0 == pytest.approx(c0, abs=0.5 / 256)
        assert line.c1 == pytest.approx(c1, abs=0.5 / 1024)
        assert line.c2 == pytest.approx(c2, abs=0.5 / 1024000)
        assert line.c3 == pytest.approx(c3, abs=0.5 / 2**28)
        assert line.view_range_m == pytest.approx(view, abs=0.5 / 256)
