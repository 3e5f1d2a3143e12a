"""Maneuvers that change who heads a platoon, in whole runs (8 cars at 90 km/h, noisy sensors,
signed V2V): the leader leaves and hands over, a platoon splits in two, two merge into one, a
car joins at the front. A car that comes to head a platoon drives on its radar
(``AgentCore._gap_order``): the speed it had, and the inter-platoon headway (2.0 s) to
whatever is ahead in its lane.

Seed 0 here (the test run's time); seeds 0-2 clean and 0-4 under loss measured for the
closing note with ``platoon-experiment sweep`` (README's table)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from platoon.agent import spacing
from platoon.sim.outputs.result import Trace
from platoon.sim.scene.scenarios import make_scenario
from platoon.sim.world.world import agent_config
from tests.conftest import sim_config
from tests.system.test_maneuvers import assert_process_equals_inproc_under_loss, run_maneuver


def headways_at_end(trace: Trace) -> list[float]:
    """Each car's time headway (the gap less the standstill distance, over its speed) to the
    car before it in index order at the run's end (s)."""
    x, v = trace.x_m[-1], trace.v_mps[-1]
    s0 = sim_config().control.upper.standstill_m
    out = []
    for i in range(1, len(x)):
        h = spacing.time_headway_s(float(x[i - 1] - x[i] - trace.lengths_m[i - 1]), float(v[i]), s0)
        assert h is not None
        out.append(h)
    return out


@pytest.mark.parametrize("seed", [0])
def test_the_leader_leaves_and_hands_over(seed: int) -> None:
    """Vehicle 0 leaves: the formation drops it at once with vehicle 1 first (signed by 0, a
    handover), 0's driver changes lane, and the leave is done when 0 is out of the lane; 1
    heads the platoon from then on at the speed it had (within 0.5 m/s of 90 km/h at the end),
    the others following it in CACC."""
    s, tr, m = run_maneuver("leave-leader", seed, ("leave", 0, 0))
    assert m.string_stable is True
    assert s.formation == [list(range(1, 8))]
    out = [e for e in s.events if e.vehicle == 0 and e.detail == "its driver is in the new lane"]
    assert len(out) == 1 and m.done_s is not None and m.done_s - out[0].t_s < 1.0, (out, m)
    assert np.abs(tr.v_mps[-1, 1:] - 25.0).max() < 0.5, tr.v_mps[-1]
    assert all(g == pytest.approx(0.6, abs=0.05) for g in headways_at_end(tr)[1:])


@pytest.mark.parametrize("seed", [0])
def test_a_split_opens_the_inter_platoon_gap(seed: int) -> None:
    """Vehicle 4 splits the platoon before it: two formations at once, [0-3] and [4-7]; 4
    heads the rear one and falls back to 2.0 s behind 3 (done within 15 s: the gap opens at
    the maneuvers' comfort rate); the cars behind it brake no harder than it does (the opening
    is string stable)."""
    s, tr, m = run_maneuver("split", seed, ("split", 4, 4))
    a = tr.a_mps2
    assert m.string_stable is True
    assert m.duration_s is not None and m.duration_s < 15.0, m
    assert s.formation == [[0, 1, 2, 3], [4, 5, 6, 7]]
    hardest = a[:, 4:].min(axis=0)
    assert all(h >= hardest[0] - 0.02 for h in hardest[1:]), hardest
    gaps = headways_at_end(tr)
    assert gaps[3] == pytest.approx(2.0, abs=0.1), gaps  # 4 behind 3
    assert all(g == pytest.approx(0.6, abs=0.05) for g in gaps[:3] + gaps[4:]), gaps


@pytest.mark.parametrize("seed", [0])
def test_two_platoons_merge_into_one(seed: int) -> None:
    """Two platoons of 4, the rear one 100 m behind: its head asks to merge at 2 s, its
    platoon is the front one's tail at once (one formation), and it closes up within 30 s;
    the cars behind it accelerate and brake no harder than it does."""
    s, tr, m = run_maneuver("merge", seed, ("merge", 4, 4))
    a = tr.a_mps2
    assert m.string_stable is True
    assert m.duration_s is not None and m.duration_s < 30.0, m
    assert s.formation == [list(range(8))]
    one = [
        e for e in s.events if e.kind == "maneuver" and e.detail == f"platoon 0: {list(range(8))}"
    ]
    assert one and one[0].t_s - m.requested_s < 1.0, one
    peak, hardest = a[:, 4:].max(axis=0), a[:, 4:].min(axis=0)
    assert all(p <= peak[0] + 0.02 for p in peak[1:]), peak
    assert all(h >= hardest[0] - 0.02 for h in hardest[1:]), hardest
    gaps = headways_at_end(tr)
    assert all(g == pytest.approx(0.6, abs=0.05) for g in gaps), gaps


@pytest.mark.parametrize("seed", [0])
def test_a_join_at_the_front(seed: int) -> None:
    """Vehicle 7, in the next lane 10 m ahead of the platoon's head (vehicle 1) at +1 m/s,
    asks to join at the front: it waits for the room 1 needs behind it (by 1's BSM), its
    driver changes lane, it leads the formation and 1 follows it, closed up within 25 s of the
    request; no car behind 1 brakes or accelerates harder than 1 does."""
    s, tr, m = run_maneuver("join-front", seed, ("join", 7, 0))
    a = tr.a_mps2
    assert m.string_stable is True
    assert m.duration_s is not None and m.duration_s < 25.0, m
    assert s.formation == [[7, 1, 2, 3, 4, 5, 6]]
    assert "its driver changes lane in (2 -> 1)" in {e.detail for e in s.events}
    peak, hardest = a[:, 1:7].max(axis=0), a[:, 1:7].min(axis=0)
    assert all(p <= peak[0] + 0.02 for p in peak[1:]), peak
    assert all(h >= hardest[0] - 0.02 for h in hardest[1:]), hardest
    switched = [e for e in s.events if e.vehicle == 1 and e.kind == "target"]
    assert switched and switched[-1].detail.endswith("-> vehicle 7"), switched


@pytest.mark.parametrize("scenario", ["leave-leader", "split", "merge", "join-front"])
def test_lockstep_process_equals_inproc_under_loss(tmp_path: Path, scenario: str) -> None:
    """As for the other maneuvers (``test_maneuvers``): the handover, a new platoon's
    formation, a merge's successor and a front joiner's BSM source in agent processes."""
    assert_process_equals_inproc_under_loss(tmp_path, scenario)


def test_only_the_worlds_leader_is_driven_by_its_driver() -> None:
    """In a protocol run the agent of vehicle 0 (the world's leader model, no plant) commands
    nothing; the head of the second platoon is a car its agent drives."""
    cfg = sim_config(scenario="merge")
    scenario = make_scenario(cfg.scenario, cfg.seed, cfg.control.dt_s)
    driven = [agent_config(cfg, i, scenario).driven for i in range(cfg.vehicles)]
    assert driven == [True] + [False] * 7
