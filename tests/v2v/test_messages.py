"""The BSM codec: round trip, bounds, size on the wire."""

import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from platoon.v2v.messages import BSM_DECODER, BSM_VERSION, Bsm, encode


def bsm(**kw: object) -> Bsm:
    base = dict(
        version=BSM_VERSION,
        msg_count=5,
        temp_id=0xDEADBEEF,
        vehicle_id=2,
        generation_time_us=12_000_000,
        x_m=-35.2,
        y_m=0.0,
        speed_mps=27.8,
        heading_rad=0.0,
        accel_mps2=-1.25,
        yaw_rate_radps=0.0,
        brake_applied=True,
        length_m=4.87,
        width_m=1.85,
        platoon_id="p1",
        platoon_index=2,
        commanded_accel_mps2=-1.4,
        control_mode="cacc",
        vehicle_class="car",
        brake_capability_mps2=9.0,
    )
    base.update(kw)
    return Bsm(**base)  # type: ignore[arg-type]


@given(
    count=st.integers(0, 127),
    t=st.integers(0, 2**62),
    v=st.floats(0, 163.82),
    a=st.floats(-20, 20),
    mode=st.sampled_from(["leader", "cacc", "acc", "manual", "safe-stop"]),
)
def test_round_trip(count: int, t: int, v: float, a: float, mode: str) -> None:
    m = bsm(msg_count=count, generation_time_us=t, speed_mps=v, accel_mps2=a, control_mode=mode)
    assert BSM_DECODER.decode(encode(m)) == m


# The msgpack specification's encodings (github.com/msgpack/msgpack/blob/master/spec.md), as
# the field's type and value select them: (format, bytes on the wire).
MSGPACK_SIZE = {
    "array 16": 3,  # 0xdc + a 16-bit count: an array of 16..65535 items (fixarray holds 15)
    "positive fixint": 1,  # 0..127 in the type byte
    "uint 32": 5,  # 0xce + 4 bytes: 2^16..2^32 - 1
    "float 64": 9,  # 0xcb + 8 bytes: msgspec writes every Python float as float 64
    "true": 1,  # 0xc3
    "fixstr": 1,  # 0xa0 | length, then the UTF-8 bytes: up to 31 of them
}


def test_encoded_size() -> None:
    """msgpack array of the 20 fields (no names, ``array_like``): 120 bytes for the BSM above,
    field by field from the msgpack specification. It is every BSM's size while its
    temporary id (random 32 bits) is at least 2^16 and its time from 65.536 ms to 71 min
    (uint 32), its mode "cacc", its platoon "p1" and its class "car": 119 for "acc", 122 for
    "leader", 128 for a "heavy-truck". (J2735 UPER Part I: about 39 B; the 1609.2-signed BSM
    about 180 B, facts.md.)"""
    m = bsm()
    fields = [
        ("array 16", None),
        ("positive fixint", m.version), ("positive fixint", m.msg_count),
        ("uint 32", m.temp_id), ("positive fixint", m.vehicle_id),
        ("uint 32", m.generation_time_us),
        *[("float 64", getattr(m, f)) for f in (
            "x_m", "y_m", "speed_mps", "heading_rad", "accel_mps2", "yaw_rate_radps"
        )],
        ("true", m.brake_applied),
        ("float 64", m.length_m), ("float 64", m.width_m),
        ("fixstr", m.platoon_id), ("positive fixint", m.platoon_index),
        ("float 64", m.commanded_accel_mps2), ("fixstr", m.control_mode),
        ("fixstr", m.vehicle_class), ("float 64", m.brake_capability_mps2),
    ]  # fmt: skip
    assert len(fields) == 1 + len(Bsm.__struct_fields__) == 21
    # (each value is inside its format's range, so the format is the one msgpack must use)
    assert all(0 <= v <= 127 for f, v in fields if f == "positive fixint")
    assert all(2**16 <= v < 2**32 for f, v in fields if f == "uint 32")
    expected = sum(MSGPACK_SIZE[f] + (len(v.encode()) if f == "fixstr" else 0) for f, v in fields)
    assert expected == 120
    raw = encode(m)
    assert len(raw) == expected
    # The reference implementation (msgpack-python, distributed's own wire format) writes the
    # same bytes for the same list of values.
    import msgpack

    assert raw == msgpack.packb([getattr(m, f) for f in Bsm.__struct_fields__])


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("accel_mps2", math.nan),
        ("accel_mps2", math.inf),
        ("speed_mps", -1.0),
        ("speed_mps", 200.0),
        ("msg_count", 128),
        ("x_m", -math.inf),
        ("yaw_rate_radps", 9.0),
        ("control_mode", "turbo"),
        ("temp_id", 2**32),
        ("vehicle_id", -1),
    ],
)
def test_out_of_range_fields_are_rejected(field: str, value: object) -> None:
    raw = msgspec.msgpack.encode(
        [getattr(bsm(), f) if f != field else value for f in Bsm.__struct_fields__]
    )
    with pytest.raises(msgspec.ValidationError):
        BSM_DECODER.decode(raw)
