"""The perception scenarios end to end: the target chosen on curves, without lane lines, at a
cut-in and a cut-out, scored against the truth; both backends give the same trace."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.backends.process import run_process
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Event, Summary
from tests.conftest import sim_config
from tests.system.test_process import TRACE_FIELDS


def targets(s: Summary, vehicle: int) -> list[Event]:
    return [e for e in s.events if e.kind == "target" and e.vehicle == vehicle]


STEP_S = 0.01  # the agents' and the world's 100 Hz step (the paper's MicroAutoBox loop)
SCAN_S = 0.05  # the Delphi ESR's scan period (facts.md)


def scans(duration_s: float) -> int:
    """How many scans a follower's agent is scored on in a run of ``duration_s``: the world
    steps k = 0 .. duration / STEP_S (both ends: a run of T s has T / STEP_S + 1 steps), the
    radar scans at every (SCAN_S / STEP_S)-th of them from k = 0, and the agent reports its
    choice for a scan in the step the scan comes (``platoon.sim.world.surround``): one
    frame per scan, the first at 0 s and the last at the run's end."""
    steps = round(duration_s / STEP_S)
    per_scan = round(SCAN_S / STEP_S)
    return steps // per_scan + 1


CUT_IN_S = 31.0


@pytest.fixture(scope="module")
def cut_in() -> Summary:
    return summarize(run_inproc(sim_config(scenario="cut-in", vehicles=4, duration_s=CUT_IN_S)))


def test_cut_in_taken_within_300_ms_gap_opened_gently_predecessor_back(
    cut_in: Summary,
) -> None:
    s = cut_in
    assert not s.collision and s.min_gap_m > 5.0
    ev = targets(s, 3)
    assert [e.detail for e in ev] == ["vehicle 2 -> car 1000", "car 1000 -> vehicle 2"]
    for e in ev:  # the true change: the car's centre crossing into (out of) the lane
        assert e.latency_s is not None and abs(e.latency_s) <= 0.3
    assert 11.5 <= ev[0].t_s <= 12.5 and 28.5 <= ev[1].t_s <= 29.5
    # It opened the gap without braking harder than 3.5 m/s^2 (ISO 15622's ACC limit).
    f3 = s.followers[2]
    assert f3.max_abs_accel_mps2 <= 3.5
    # CACC gave way behind the stranger (its BSMs are nobody's): ACC while the new track
    # settles, then degraded CACC on the radar's estimate of it; and came back.
    modes = [
        (e.detail, e.reason)
        for e in s.events
        if e.kind == "mode" and e.vehicle == 3 and e.t_s > 1.0
    ]
    assert modes == [
        ("cacc -> acc", "estimate settling"),
        ("acc -> dcacc", "bsm not the radar target's"),
        ("dcacc -> cacc", "v2v"),
    ]
    p3 = s.perception[2]
    assert p3.accuracy >= 0.99
    assert [p.frames for p in s.perception] == [scans(CUT_IN_S)] * 3 == [621] * 3
    # Nobody else was disturbed in their choice.
    assert all(p.accuracy == 1.0 for i, p in enumerate(s.perception) if i != 2)
    assert [p.both_lines_missing_ratio for p in s.perception] == [0.0] * 3


def test_cut_out_reveals_a_slower_car_taken_within_300_ms() -> None:
    s = summarize(run_inproc(sim_config(scenario="cut-out", vehicles=3, duration_s=30.0)))
    assert not s.collision and s.min_gap_m > 10.0
    (ev,) = targets(s, 1)
    assert ev.detail == "vehicle 0 -> car 1000"
    assert ev.latency_s is not None and abs(ev.latency_s) <= 0.3
    assert s.followers[0].max_abs_accel_mps2 <= 3.5


def test_acc_on_curves_without_lines_picks_the_lane_where_the_baselines_miss() -> None:
    """ACC at 1.8 s (47 m at 90 km/h) through the 250 m S-curves with the lines gone on long
    stretches (``lane-loss``, the left curve among them): the naive window loses the car ahead
    in the curves; held lines and the yaw-rate path carry the agent through."""
    s = summarize(run_inproc(sim_config(
        scenario="lane-loss", vehicles=3, duration_s=36.0, controller="acc", headway_s=1.8,
    )))  # fmt: skip
    assert not s.collision
    for p in s.perception:
        assert p.both_lines_missing_ratio >= 0.3
        assert p.accuracy >= 0.98
        assert p.baseline_accuracy < 0.8  # measured: 0.56-0.66 over 90 s
        assert p.accuracy >= p.yaw_rate_accuracy


def test_curve_in_both_backends_is_the_same_run(tmp_path: Path) -> None:
    cfg = sim_config(scenario="curve", vehicles=3, duration_s=6.0)
    proc = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    for f in TRACE_FIELDS:
        assert np.array_equal(getattr(proc.trace, f), getattr(inproc.trace, f)), f
    assert proc.perception == inproc.perception
    assert [p.frames for p in proc.perception] == [scans(cfg.duration_s)] * 2 == [121] * 2
