"""The DBC codec on real python-can buses, and quantize() against the real codec."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon.agent.can_io import (
    ACCEL,
    BRAKE_CMD,
    GNSS,
    RADAR_FIRST,
    STEERING_REPORT,
    THROTTLE_CMD,
    Codec,
    layout,
    open_bus,
    parse_can_spec,
    quantize,
)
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
