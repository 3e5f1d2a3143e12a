"""The run's records (platoon/sim/outputs/records.py): their JSON is the summary's, key for key."""

from __future__ import annotations

import json
import math

import msgspec

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Event, summary_json
from platoon.sim.outputs.watch import EVENT_DECODER, EVENT_ENCODER
from tests.conftest import sim_config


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


# The run summary's keys in the order --json has always written them (DESIGN.md's, then the
# ones the code added), and the two only some runs have.
SUMMARY_KEYS = [
    "scenario", "leader", "controller", "headway_s", "vehicles", "backend", "seed", "sim_s",
    "collision", "collision_speed_mps", "min_gap_m", "min_ttc_s", "string_stable",
    "amplification_l2_accel", "amplification_peak_spacing_error", "followers", "v2v", "inputs",
    "perception", "links", "headway_held_max_s", "promises_given_up", "timing", "events",
    "scenario_events", "maneuvers", "formation", "energy",
]  # fmt: skip


def test_the_summary_json_keeps_its_keys_order_and_infinity() -> None:
    s = summarize(run_inproc(sim_config(vehicles=3, duration_s=1.0, backend="inproc")))
    d = json.loads(summary_json(s))
    assert list(d) == SUMMARY_KEYS
    assert list(d["followers"][0]) == [
        "index", "rms_spacing_error_m", "max_abs_spacing_error_m", "rms_time_gap_error_s",
        "max_abs_accel_mps2", "min_gap_m", "rms_accel_mps2", "rms_jerk_mps3",
    ]  # fmt: skip
    assert list(d["links"][0]) == [
        "vehicle", "headway_held_s", "widened_s", "emergency_s", "bound", "bound_s",
    ]  # fmt: skip
    assert list(d["energy"][0]) == [
        "vehicle", "model", "distance_m", "fuel_l_per_100km", "wheel_kwh_per_100km",
        "drag_ratio_mean", "fuel_alone_l_per_100km", "wheel_alone_kwh_per_100km",
    ]  # fmt: skip
    assert list(d["links"][0]["headway_held_s"]) == ["min", "mean", "max"]
    # A ratio over a zero norm is infinite, and written as the JSON module writes it.
    text = summary_json(msgspec.structs.replace(s, amplification_l2_accel=[math.inf, 1.0]))
    assert '"amplification_l2_accel": [Infinity, 1.0]' in text
    # The keys only some runs have come last, when they have them.
    some = msgspec.structs.replace(s, leader_profile="lead.csv", warnings=["repaired"])
    assert list(json.loads(summary_json(some))) == [*SUMMARY_KEYS, "leader_profile", "warnings"]
