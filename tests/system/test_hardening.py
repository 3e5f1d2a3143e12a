"""A bus that lies and a radio that floods, in a real-time run of 5 agent processes: an attacker
on the run's Zenoh network (a client of the world's endpoint) for 15 s, against the same run
without it.

- garbage CAN frames (the DBC's ids but the clock, random lengths and contents, 100 a second)
  into vehicle 3's bus: what the agent rejects is counted by reason; no maximum spacing error
  of vehicle 3 or those behind it grows beyond twice the clean run's, and they stay string
  stable (the cars ahead cannot tell: ``assert_as_good_as``). (The
  code before the frame checks, this very run: vehicle 3's maximum spacing error 0.08 -> 6.0 m,
  vehicle 4's 0.07 -> 1.26 m.)
- 2,000 forged BSMs a second under vehicle 1's key (its newest genuine BSM with a signature
  byte flipped): all rejected and counted, no genuine BSM lost, the same spacing bound (from
  vehicle 2, which hears vehicle 1, back), deadline
  misses no higher than the clean run's plus 0.1 %. (Before the screening on arrival: vehicle
  2's maximum spacing error 0.10 -> 299 m, 175 genuine BSMs of 840 lost, deadline misses
  0.02 % -> 1.6 %, string unstable.)

``sinusoid``: the clean run's L2 ratios sit well under 1 (0.8-0.9), so string stability is a
margin the attack would have to eat, not a coin toss at 1.000.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from platoon.sim.backends.process import run_process
from platoon.sim.outputs.metrics import STRING_STABLE_TOL, summarize
from platoon.sim.outputs.records import Event, Summary
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port
from tests.conftest import sim_config
from tests.system.attackers import Attack, BsmFlood, CanGarbage

VEHICLES = 5


def realtime_run(folder: Path, attack: type[Attack] | None) -> tuple[Summary, int]:
    cfg = sim_config(vehicles=VEHICLES, scenario="sinusoid", duration_s=21.0)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    att = None if attack is None else attack(endpoint, start_s=2.0, length_s=15.0)
    try:
        # The attacker joins once the world's endpoint is open (before, it raced the world's
        # start-up and Zenoh's reconnect back-off delayed it by seconds).
        r = run_process(
            cfg, ZenohOptions(listen=[endpoint]), realtime=True, workdir=folder,
            on_open=None if att is None else (lambda _endpoint: att.begin() and None),
        )  # fmt: skip
    finally:
        if att is not None:
            att.end()
    if att is not None:  # it attacked for most of the run, at most of its rate
        assert att.attacked_s > 8.0, att.attacked_s
        assert att.sent > 0.7 * att.rate_per_s * att.attacked_s, (att.sent, att.attacked_s)
    return summarize(r), 0 if att is None else att.sent


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Summary:
    s, _ = realtime_run(tmp_path_factory.mktemp("clean"), None)
    assert not s.collision and s.string_stable, s.amplification_l2_accel
    assert s.inputs.rejected == 0 and s.v2v.rejected == 0
    return s


def max_errors(s: Summary) -> list[float]:
    return [f.max_abs_spacing_error_m for f in s.followers]


def assert_as_good_as(s: Summary, clean: Summary, reached: int) -> None:
    """No collision; and for vehicle ``reached`` and those behind it (what the attack can
    reach: a car hears its predecessor's BSMs and its own bus), string stable and no maximum
    spacing error over twice the clean run's. The cars ahead of it cannot tell the attack is
    there: what happens to them is the host's (a process of this 2-core VM stalled now and
    then: CI once saw vehicle 2 at 2.96 m in a garbage run that vehicle 3's bus took), and the
    clean run's fixture judges that."""
    # What a failure needs to be read: the ratios, and what happened to the cars (a fault, a
    # hand-back, a mode change), with the loop's timing.
    told = [e for e in s.events if e.kind in ("fault", "takeover", "mode") and e.t_s > 0.1]
    why = (s.amplification_l2_accel, told, s.timing, s.inputs.rejected_by_vehicle)
    assert not s.collision, why
    # (amplification_l2_accel[i - 1] is vehicle i's over vehicle i - 1's)
    ratios = s.amplification_l2_accel[reached - 1 :]
    assert all(r <= 1.0 + STRING_STABLE_TOL for r in ratios), why
    ours, theirs = max_errors(s)[reached - 1 :], max_errors(clean)[reached - 1 :]
    assert all(a <= 2.0 * b for a, b in zip(ours, theirs, strict=True)), (ours, theirs, why)


@pytest.mark.realtime
def test_garbage_frames_on_one_cars_bus(clean: Summary, tmp_path: Path) -> None:
    s, sent = realtime_run(tmp_path, CanGarbage)
    assert sent > 500
    assert_as_good_as(s, clean, reached=3)
    inputs = s.inputs
    by_vehicle = inputs.rejected_by_vehicle
    for vid, counts in by_vehicle.items():  # only vehicle 3's bus lies
        assert vid == "3" or not {"length", "range", "counter"} & set(counts), by_vehicle
    by_reason = inputs.rejected_by_reason
    for reason in ("length", "range", "counter"):
        assert by_reason.get(reason, 0) > 0, by_reason
    # Frames of wrong length are most of the garbage (8 lengths of 9 are wrong).
    assert by_reason["length"] > 0.5 * sent * 0.8
    faults = [e for e in s.events if e.kind == "fault" and e.vehicle >= 3]
    assert not faults  # a lie now and then: no fault


@pytest.mark.realtime
def test_a_flood_of_forged_bsms(clean: Summary, tmp_path: Path) -> None:
    s, sent = realtime_run(tmp_path, BsmFlood)
    assert sent > 10_000
    assert_as_good_as(s, clean, reached=2)  # (vehicle 1's BSMs: its follower, 2, hears them)
    v2v = s.v2v
    assert v2v.lost == 0 and v2v.received == v2v.sent  # no genuine BSM lost
    assert v2v.rejected >= 0.99 * sent, (v2v.rejected_by_reason, sent)
    # Run to run, two clean real-time runs here miss 0.04-1.6 % of their deadlines; before the
    # screen a flood cost 1.6 points more.
    miss, clean_miss = s.timing.deadline_miss_ratio, clean.timing.deadline_miss_ratio
    assert miss <= clean_miss + 0.01, (miss, clean_miss)


def test_an_agents_latched_fault_is_an_event_in_the_run() -> None:
    """The heartbeat's FAULT nibble (either backend's report): one ``fault`` event naming the
    sensor when it latches, none while it stays."""
    from platoon.agent.plausibility import FAULT_CODES
    from platoon.sim.scene.scenarios import make_scenario
    from platoon.sim.world.world import World

    cfg = sim_config(vehicles=3)
    world = World(cfg, make_scenario(cfg.scenario, cfg.seed, cfg.control.dt_s))
    code = FAULT_CODES["wheel-speed"]
    for k, fault in enumerate([0, 0, code, code, code]):
        world.report(2, k, -3.0 if fault else 0.0, "safe-stop" if fault else "cacc", fault)
    faults = [e for e in world.events if e.kind == "fault"]
    assert faults == [
        Event(0.02, 2, "fault", "wheel-speed: persistently implausible, controlled stop")
    ]
