"""The run's records (platoon/sim/outputs/records.py): their JSON is the summary's, key for key."""

from __future__ import annotations

import msgspec

from platoon.sim.outputs.records import Event
from platoon.sim.outputs.watch import EVENT_DECODER, EVENT_ENCODER


def test_an_event_writes_the_fields_of_its_kind_only() -> None:
    """The four fields always, then only what its kind set: a target switch's unknown latency
    is null (not left out), a mode change without a reason has no ``reason``."""
    enc = EVENT_ENCODER.encode
    assert enc(Event(0.01, 1, "mode", "acc -> cacc")) == (
        b'{"t_s":0.01,"vehicle":1,"kind":"mode","detail":"acc -> cacc"}'
    )
    target = Event(12.3, 2, "target", "vehicle 1 -> car 9", latency_s=None)
    assert enc(target) == (
        b'{"t_s":12.3,"vehicle":2,"kind":"target","detail":"vehicle 1 -> car 9","latency_s":null}'
    )
    mode = Event(3.0, 4, "mode", "cacc -> dcacc", reason="bsm stale")
    assert msgspec.to_builtins(mode) == {
        "t_s": 3.0, "vehicle": 4, "kind": "mode", "detail": "cacc -> dcacc", "reason": "bsm stale"
    }  # fmt: skip


def test_an_event_read_back_is_the_one_written() -> None:
    for ev in (
        Event(0.5, -1, "collision", "vehicle 2 hit vehicle 1 at 3.10 m/s"),
        Event(7.25, 1, "aeb", "warning", ttc_s=2.5),
        Event(7.3, 1, "aeb", "off", ttc_s=None),
        Event(1.0, 3, "target", "none -> vehicle 2", latency_s=-0.05),
    ):
        assert EVENT_DECODER.decode(EVENT_ENCODER.encode(ev)) == ev
