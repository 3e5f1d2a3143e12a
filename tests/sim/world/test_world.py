"""The world's own bookkeeping: what it records of a collision."""

from __future__ import annotations

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.metrics import summarize
from platoon.sim.scene.profiles import BrakingLeader
from platoon.sim.scene.scenarios import Scenario
from tests.conftest import sim_config


def test_a_collision_has_its_pair_and_its_impact_speed() -> None:
    """A kinematic leader that brakes at its full 9 m/s^2 from 15 m/s 3.5 m ahead of its
    follower, which holds the 0.1 s asked of it (a research run, the floor off): the follower
    hits it. The summary's impact speed is the closing speed at the step the world saw the
    bumpers meet, and the event names the pair."""
    sc = Scenario("too-close", BrakingLeader(15.0, 9.0, 1.0), 5.0, 15.0)
    cfg = sim_config(vehicles=2, headway_s=0.1, backend="inproc", headway_floor=False)
    r = run_inproc(cfg, scenario=sc)
    s = summarize(r)
    assert r.trace is not None and s.collision
    closing = r.trace.v_mps[-1, 1] - r.trace.v_mps[-1, 0]
    assert r.trace.gap_m[-1, 1] <= 0.0 < r.trace.gap_m[-2, 1]
    assert s.collision_speed_mps == closing > 1.0
    (event,) = [e for e in s.events if e.kind == "collision"]
    assert event.detail == f"vehicle 1 hit vehicle 0 at {closing:.2f} m/s"


def test_no_collision_no_impact_speed() -> None:
    sc = Scenario("cruise", BrakingLeader(15.0, 8.0, 1e9), 2.0, 15.0)
    s = summarize(run_inproc(sim_config(vehicles=2, backend="inproc"), scenario=sc))
    assert not s.collision and s.collision_speed_mps is None


def test_a_formation_is_on_the_road_when_each_members_predecessor_is_the_car_ahead() -> None:
    from platoon.sim.world.maneuvers import formation_on_road

    # Cars 0-3 in one lane in that order; 4 in the next lane; two platoons.
    ahead: list[int | None] = [None, 0, 1, 2, None]
    assert formation_on_road([[0, 1, 2, 3], [4]], ahead)
    assert not formation_on_road([[0, 2, 3], [4]], ahead)  # 1 (no member) sits between 0 and 2
    assert not formation_on_road([[0, 1, 2, 3, 4]], ahead)  # 4 is in another lane
    assert formation_on_road([[0, 1], [2, 3]], ahead)  # a split: 2 heads, behind 1's tail


def test_a_maneuver_is_string_stable_when_no_car_behind_the_mover_is_harsher() -> None:
    """``ManeuverLog.stability``: the car behind a joiner and those behind it, at their peaks
    over the maneuver's time, each no harsher than the one ahead (0.02 m/s^2)."""
    from platoon.sim.world.maneuvers import ManeuverLog
    from platoon.v2v.management import Formation, JoinRequest, Plan

    def log_of_a_join() -> ManeuverLog:
        log = ManeuverLog(None, [[0, 1, 2, 4, 5]], lambda t, v, d: None)  # type: ignore[arg-type]
        log._message(3, JoinRequest(7, 3, 0, "before", 4, -60.0, 25.0, 4.87), 1.0)
        plan = Plan(7, "join", 3, 3, "open-gap", opener=4, gap_m=21.9)
        log._message(0, Formation(0, 1, [0, 1, 2, 4, 5], plan), 1.1)
        log._message(0, Formation(0, 2, [0, 1, 2, 3, 4, 5], None), 9.0)  # done
        return log

    peaks = {4: (1.0, -1.0), 5: (0.9, -0.99)}  # 5, behind the opener 4, is gentler
    log = log_of_a_join()
    log.stability(lambda t0, t1, v: peaks[v])
    (rec,) = log.records.values()
    assert (rec.result, rec.string_stable) == ("done", True)
    peaks[5] = (0.9, -1.2)  # 5 brakes harder than 4: the opening amplified
    log = log_of_a_join()
    log.stability(lambda t0, t1, v: peaks[v])
    assert next(iter(log.records.values())).string_stable is False
