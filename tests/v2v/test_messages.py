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


def test_encoded_size() -> None:
    """msgpack array of the 18 fields: 103 bytes for a typical BSM (J2735 UPER Part I: ~39 B;
    the 1609.2-signed BSM about 180 B, facts.md)."""
    size = len(encode(bsm()))
    assert 80 <= size <= 120, size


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
