"""Scenario registry: the leader's motion, the default duration and the initial state.

- ``paper-idm``: the paper's target (IDM): accelerates to 20 km/h, set speed 25 km/h at 25 s, then
  stops behind a virtual obstacle placed 40 m ahead at 50 s (facts.md: v0 = 5.6 then 6.9 m/s).
- ``urban``: a seeded, human-like stop-and-go city drive: IDM between traffic lights 100-350 m
  apart, 70 % of them red for 5-25 s from when the driver sees them (100 m), set speed
  30-60 km/h, changing at each light.
- ``sinusoid``: Plexe's canonical test, 100 km/h +- 10 km/h at 0.2 Hz, from 5 s on.
- ``braking``: cruise at 100 km/h, then the leader brakes at 8 m/s^2 to a stop at 10 s.
- ``emergency-stop``: cruise at 90 km/h; at 10 s the first vehicle brakes at its full capability
  to a stop (what its BSMs say it brakes at: the Fusion's 9 m/s^2, a truck's 5), with any mix of
  ``--vehicle-models``.
- ``truck-platoon``: trucks (``truck-40t``, unless ``--vehicle-models`` says otherwise) at
  85 km/h on a motorway that climbs and falls 2 % (``road.motorway_grades``).
- ``mixed``: two trucks and then cars (the order the safety model prefers:
  ``platoon.agent.safety``), at 90 km/h slowing to 60 km/h at 1 m/s^2 and back at 0.15 m/s^2
  (a loaded truck gains 0.2 m/s^2 at most at 90 km/h).
- a replayed trace (``--leader-profile CSV``) replaces the scenario's leader: replayed as a
  smooth motion through its samples (``TraceLeader``), small holes filled (``read_speed_profile``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from platoon.errors import ConfigError
from platoon.sim.scene.drivers import IdmParams
from platoon.sim.scene.maneuvers import ManeuverSpec
from platoon.sim.scene.profiles import (
    BrakingLeader,
    IdmLeader,
    Leader,
    RedLight,
    SinusoidLeader,
    TimedStop,
    TraceLeader,
    read_speed_profile,
)
from platoon.sim.scene.road import BUILTIN as BUILTIN_ROADS
from platoon.sim.scene.road import motorway_grades, road_spec, s_curves
from platoon.sim.scene.traffic import LaneChange, LaneLoss, SceneSpec, TrafficSpec
from platoon.units import kmh_to_mps


@dataclass
class Scenario:
    name: str
    leader: Leader
    duration_s: float
    initial_speed_mps: float
    events: dict[str, float] = field(default_factory=dict)
    # What the scenario's input needed repaired (one line each, for the command line to print:
    # a library does not write to stderr).
    warnings: list[str] = field(default_factory=list)
    # A road with lanes, traffic and lane lines (platoon.sim.scene.traffic); None: the single-lane
    # straight road where the radar's only object is the predecessor.
    scene: SceneSpec | None = None
    # The platoon protocol (``platoon.agent.membership``): the platoons at the start, each
    # front to back (None: one platoon of every vehicle in index order, fixed, without the
    # protocol); a vehicle in none is a free car. ``start``: vehicles placed otherwise than
    # formed at the policy's gap: vehicle -> (its gap to the vehicle before it in index order,
    # m; its speed, m/s). ``maneuvers``: what the drivers ask for, and when.
    platoons: list[list[int]] | None = None
    # The catalogue's models the scenario is for (``SimConfig.vehicle_models``: one for all
    # or one per vehicle), where the run's configuration names none.
    vehicle_models: list[str] | None = None
    start: dict[int, tuple[float, float]] = field(default_factory=dict)
    maneuvers: list[ManeuverSpec] = field(default_factory=list)


def paper_idm(seed: int, dt_s: float) -> Scenario:
    leader = IdmLeader(
        set_speeds=[(0.0, kmh_to_mps(20.0)), (25.0, kmh_to_mps(25.0))],
        stops=[TimedStop(t_s=50.0, ahead_m=40.0)],
    )
    return Scenario("paper-idm", leader, 75.0, 0.0, {"set_speed_change_s": 25.0, "stop_s": 50.0})


def urban(seed: int, dt_s: float) -> Scenario:
    rng = np.random.default_rng([seed, 0x5552])  # "UR": a stream of its own
    duration = 300.0
    lights: list[RedLight] = []
    x = 0.0
    for _ in range(40):  # more lights than 300 s can reach
        x += float(rng.uniform(100.0, 350.0))
        red = float(rng.uniform(5.0, 25.0)) if rng.random() < 0.7 else 0.0
        lights.append(RedLight(x_m=x, red_s=red))
    speeds = [kmh_to_mps(float(rng.uniform(30.0, 60.0))) for _ in lights]
    leader = IdmLeader(
        set_speeds=[(0.0, kmh_to_mps(float(rng.uniform(30.0, 50.0))))],
        lights=lights,
        speed_changes_at_lights=speeds,
    )
    return Scenario("urban", leader, duration, 0.0)


def sinusoid(seed: int, dt_s: float) -> Scenario:
    vc = kmh_to_mps(100.0)
    return Scenario(
        "sinusoid",
        SinusoidLeader(vc, kmh_to_mps(10.0), 0.2, 5.0),
        60.0,
        vc,
        {"oscillation_start_s": 5.0},
    )


def braking(seed: int, dt_s: float) -> Scenario:
    vc = kmh_to_mps(100.0)
    t_b = 10.0
    return Scenario("braking", BrakingLeader(vc, 8.0, t_b), 20.0, vc, {"braking_start_s": t_b})


# A step to more braking than any vehicle has: the world holds its first vehicle to what it
# has (``profiles.CappedLeader``), so that it brakes at exactly its full capability.
STEP_TO_FULL_BRAKING_MPS2 = 1000.0


def emergency_stop(seed: int, dt_s: float) -> Scenario:
    vc = kmh_to_mps(90.0)
    t_b = 10.0
    return Scenario(
        "emergency-stop", BrakingLeader(vc, STEP_TO_FULL_BRAKING_MPS2, t_b), 20.0, vc,
        {"braking_start_s": t_b},
    )  # fmt: skip


def truck_platoon(seed: int, dt_s: float, vehicles: int) -> Scenario:
    v = kmh_to_mps(85.0)
    return Scenario(
        "truck-platoon", SinusoidLeader(v, 0.0, 0.2, 0.0), 150.0, v,
        scene=SceneSpec(motorway_grades()), vehicle_models=["truck-40t"],
    )  # fmt: skip


def mixed(seed: int, dt_s: float, vehicles: int) -> Scenario:
    v, slow = kmh_to_mps(90.0), kmh_to_mps(60.0)
    t = np.arange(0.0, 120.0 + 1e-9, 0.1)
    down = 20.0 + (v - slow) / 1.0
    up = 50.0 + (v - slow) / 0.15
    speed = np.where(t < 20.0, v, np.maximum(slow, v - 1.0 * (t - 20.0)))
    speed = np.where(t < 50.0, speed, np.minimum(v, slow + 0.15 * (t - 50.0)))
    models = ["truck-40t"] * min(2, vehicles) + ["fusion"] * max(0, vehicles - 2)
    return Scenario(
        "mixed", TraceLeader(t, speed), 120.0, v,
        {"slowing_s": 20.0, "slow_s": down, "speeding_up_s": 50.0, "cruising_again_s": up},
        vehicle_models=models,
    )  # fmt: skip


# -- roads with lanes and traffic (the perception scenarios) -----------------------------------
CRUISE_MPS = 25.0  # 90 km/h: 2.5 m/s^2 of lateral acceleration on a 250 m radius


def _traffic_both_sides(v_mps: float) -> list[TrafficSpec]:
    """Slower and faster cars in both lanes beside the platoon's (lane 1 of 0-2): the slower
    ahead (the platoon overtakes them), the faster behind (they overtake the platoon)."""
    slow, fast = v_mps - 5.0, v_mps + 5.0
    cars = []
    for s in (60.0, 320.0, 650.0, 1000.0, 1400.0, 1850.0):  # slower, right lane
        cars.append(TrafficSpec(s, 0, slow))
    for s in (180.0, 800.0, 1600.0):  # slower, left lane
        cars.append(TrafficSpec(s, 2, slow + 2.0))
    for s in (-260.0, -420.0, -640.0):  # faster, left lane, from behind
        cars.append(TrafficSpec(s, 2, fast))
    for s in (-330.0, -560.0):  # faster, right lane, from behind
        cars.append(TrafficSpec(s, 0, fast - 2.0))
    return cars


def _curving_leader(v_mps: float) -> IdmLeader:
    """Slows from 90 to 68 km/h into the first curves and back up (IDM towards the set
    speeds): a leader with something for the string to carry."""
    leader = IdmLeader(set_speeds=[(0.0, v_mps), (15.0, v_mps - 6.0), (45.0, v_mps)])
    leader.v_mps = v_mps
    return leader


def curve(seed: int, dt_s: float) -> Scenario:
    """S-curves of 250 m radius with 80-160 m clothoids (``road.s_curves``), traffic slower
    and faster in both neighbouring lanes."""
    scene = SceneSpec(s_curves(), _traffic_both_sides(CRUISE_MPS))
    return Scenario("curve", _curving_leader(CRUISE_MPS), 90.0, CRUISE_MPS, scene=scene)


def lane_loss(seed: int, dt_s: float) -> Scenario:
    """``curve`` with the lane lines missing on long stretches, curves included: both lines on
    about 45 % of the way, one of them on another 15 %."""
    loss = [
        LaneLoss(250.0, 400.0, "left"),
        LaneLoss(450.0, 720.0),  # the left arc
        LaneLoss(900.0, 1150.0),  # the right arc
        LaneLoss(1250.0, 1400.0, "right"),
        LaneLoss(1550.0, 1830.0),  # the next lap's left curve
        LaneLoss(2050.0, 2300.0),
    ]
    scene = SceneSpec(s_curves(), _traffic_both_sides(CRUISE_MPS), lane_loss=loss)
    return Scenario("lane-loss", _curving_leader(CRUISE_MPS), 90.0, CRUISE_MPS, scene=scene)


def _formed_positions(n: int, v_mps: float) -> list[float]:
    """Front bumpers of a platoon formed at h = 0.6 s, 2 m standstill, 4.87 m cars (the
    defaults: where the scenario's traffic is placed relative to it)."""
    return [-(2.0 + 0.6 * v_mps + 4.87) * i for i in range(n)]


def cut_in(seed: int, dt_s: float) -> Scenario:
    """A car in the left lane merges between vehicles 2 and 3 at 10 s (a 4 s lane change: its
    centre enters the lane at 12 s), 6 m ahead of vehicle 3 at the platoon's speed, stays 15 s
    close behind vehicle 2 (IDM with a 0.2 s time gap: an aggressive driver), and leaves to the
    right lane at 27 s. On a straight three-lane road."""
    v = CRUISE_MPS
    x3 = _formed_positions(4, v)[3]
    t_c = 10.0
    # Its rear 6 m ahead of vehicle 3's front at t_c (both at v): front = x3 + 6 + 4.5.
    s0 = x3 + 6.0 + 4.5 - (v + 0.5) * t_c + v * t_c
    car = TrafficSpec(
        s0, 2, v + 0.5, v0_mps=v + 2.0,
        lane_changes=(LaneChange(t_c, 1), LaneChange(27.0, 0)),
        idm=IdmParams(time_gap_s=0.2, decel_mps2=2.0),
    )  # fmt: skip
    scene = SceneSpec(BUILTIN_ROADS["straight"], [car])
    return Scenario(
        "cut-in", SinusoidLeader(v, 0.0, 0.2, 0.0), 45.0, v,
        {"cut_in_s": t_c, "cut_out_s": 27.0}, scene=scene,
    )  # fmt: skip


def cut_out(seed: int, dt_s: float) -> Scenario:
    """The leader (vehicle 0, follower 1's predecessor) leaves for the left lane at 12 s (its
    centre leaves the lane at 14 s) and reveals a car at 72 km/h about 100 m ahead of it, which
    follower 1 approaches and follows. On a straight three-lane road."""
    v = CRUISE_MPS
    slow = TrafficSpec(150.0, 1, v - 5.0)
    scene = SceneSpec(
        BUILTIN_ROADS["straight"], [slow], platoon_lane_changes={0: (LaneChange(12.0, 2),)}
    )
    return Scenario(
        "cut-out", SinusoidLeader(v, 0.0, 0.2, 0.0), 45.0, v, {"cut_out_s": 12.0}, scene=scene
    )


# -- maneuvers (platoon.agent.membership), on a straight three-lane road at 90 km/h -------------
def join_tail(seed: int, dt_s: float, n: int) -> Scenario:
    """The last vehicle is no member: it drives 150 m behind the platoon's tail at +15 km/h and
    asks to join at the tail at 2 s."""
    v = CRUISE_MPS
    joiner = n - 1
    return Scenario(
        "join-tail", SinusoidLeader(v, 0.0, 0.2, 0.0), 40.0, v, {"request_s": 2.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"]), platoons=[list(range(joiner))],
        start={joiner: (150.0, v + kmh_to_mps(15.0))},
        maneuvers=[ManeuverSpec("join", joiner, 2.0)],
    )  # fmt: skip


def leave_middle(seed: int, dt_s: float, n: int) -> Scenario:
    """Vehicle n // 2 - 1 (3 of 8) asks to leave at 5 s: it changes lane to the left, and the
    car behind it closes up on the car ahead of it."""
    v = CRUISE_MPS
    return Scenario(
        "leave-middle", SinusoidLeader(v, 0.0, 0.2, 0.0), 40.0, v, {"request_s": 5.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"]), platoons=[list(range(n))],
        maneuvers=[ManeuverSpec("leave", max(1, n // 2 - 1), 5.0)],
    )  # fmt: skip


def join_middle(seed: int, dt_s: float, n: int) -> Scenario:
    """Vehicle 3 drives in the left lane beside vehicle 4, the place behind vehicle 2 it asks
    for at 2 s ("before 4"): vehicle 4 opens the gap, 3 changes lane into it, 4 closes up."""
    v = CRUISE_MPS
    joiner = min(3, n - 2)
    members = [i for i in range(n) if i != joiner]
    return Scenario(
        "join-middle", SinusoidLeader(v, 0.0, 0.2, 0.0), 50.0, v, {"request_s": 2.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"], platoon_lanes={joiner: 2}),
        platoons=[members], start={joiner + 1: (-4.87, v)},  # (beside the joiner)
        maneuvers=[ManeuverSpec("join", joiner, 2.0, "before", joiner + 1)],
    )  # fmt: skip


def leave_leader(seed: int, dt_s: float, n: int) -> Scenario:
    """The leader (vehicle 0) asks to leave at 5 s: it changes lane to the left and hands the
    formation to vehicle 1, which heads the platoon from then on at the speed it had."""
    v = CRUISE_MPS
    return Scenario(
        "leave-leader", SinusoidLeader(v, 0.0, 0.2, 0.0), 40.0, v, {"request_s": 5.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"]), platoons=[list(range(n))],
        maneuvers=[ManeuverSpec("leave", 0, 5.0)],
    )  # fmt: skip


def split(seed: int, dt_s: float, n: int) -> Scenario:
    """Vehicle n // 2 (4 of 8) asks at 5 s to split the platoon before it: it heads the rear
    part, which falls back to the inter-platoon headway behind the front part."""
    v = CRUISE_MPS
    return Scenario(
        "split", SinusoidLeader(v, 0.0, 0.2, 0.0), 45.0, v, {"request_s": 5.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"]), platoons=[list(range(n))],
        maneuvers=[ManeuverSpec("split", max(1, n // 2), 5.0)],
    )  # fmt: skip


def merge(seed: int, dt_s: float, n: int) -> Scenario:
    """Two platoons (of 4 and 4 in 8 vehicles), the rear one 100 m behind the front one's
    tail at the same speed; the rear one's head (vehicle n // 2) asks at 2 s to merge: its
    platoon becomes the front one's tail and closes up."""
    v = CRUISE_MPS
    k = max(1, n // 2)
    return Scenario(
        "merge", SinusoidLeader(v, 0.0, 0.2, 0.0), 50.0, v, {"request_s": 2.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"]),
        platoons=[list(range(k)), list(range(k, n))], start={k: (100.0, v)},
        maneuvers=[ManeuverSpec("merge", k, 2.0)],
    )  # fmt: skip


def join_front(seed: int, dt_s: float, n: int) -> Scenario:
    """A platoon of vehicles 1 to n - 2, headed by vehicle 1 (a car that drives on its radar
    at 90 km/h); vehicle n - 1 drives in the left lane 10 m ahead of 1's front at +1 m/s and
    asks at 2 s to join at the front: once it has the room 1 needs behind it, it changes lane
    and leads, and 1 follows it. (Vehicle 0, which the scenario's profile drives, is a car in
    the right lane 150 m ahead: the world's leader model has no plant an agent could drive,
    so it joins no platoon here.)"""
    v = CRUISE_MPS
    joiner = n - 1
    d = _formed_positions(2, v)[0] - _formed_positions(2, v)[1]  # a formed spacing
    length = 4.87
    ahead_of_1 = 10.0
    # (placed by index: the joiner's "gap" to vehicle n - 2, whose front is (n - 3) d behind 1's)
    gap = -(n - 3) * d - ahead_of_1 - length
    return Scenario(
        "join-front", SinusoidLeader(v, 0.0, 0.2, 0.0), 40.0, v, {"request_s": 2.0},
        scene=SceneSpec(BUILTIN_ROADS["straight"], platoon_lanes={0: 0, joiner: 2}),
        platoons=[list(range(1, joiner))], start={1: (150.0, v), joiner: (gap, v + 1.0)},
        maneuvers=[ManeuverSpec("join", joiner, 2.0, "front")],
    )  # fmt: skip


# Scenarios made for a platoon's size (seed, dt, vehicles).
SIZED_SCENARIOS: dict[str, Callable[[int, float, int], Scenario]] = {
    "truck-platoon": truck_platoon,
    "mixed": mixed,
}

MANEUVER_SCENARIOS: dict[str, Callable[[int, float, int], Scenario]] = {
    "join-front": join_front,
    "join-tail": join_tail,
    "join-middle": join_middle,
    "leave-middle": leave_middle,
    "leave-leader": leave_leader,
    "split": split,
    "merge": merge,
}

SCENARIOS: dict[str, Callable[[int, float], Scenario]] = {
    "paper-idm": paper_idm,
    "urban": urban,
    "sinusoid": sinusoid,
    "braking": braking,
    "emergency-stop": emergency_stop,
    "curve": curve,
    "lane-loss": lane_loss,
    "cut-in": cut_in,
    "cut-out": cut_out,
}


def scenario_names() -> list[str]:
    """Every scenario's name, sorted."""
    return sorted([*SCENARIOS, *SIZED_SCENARIOS, *MANEUVER_SCENARIOS])


def make_scenario(
    name: str,
    seed: int,
    dt_s: float,
    leader_profile: str | Path | None = None,
    road: str | Path | None = None,
    vehicles: int = 8,
) -> Scenario:
    """The scenario ``name`` (or a replayed ``leader_profile``); ``road``: on that road (a
    built-in name or a road file) instead of its own, or the single-lane straight one; a
    maneuver scenario for a platoon of ``vehicles``."""
    if name in MANEUVER_SCENARIOS and leader_profile is None:
        scenario = MANEUVER_SCENARIOS[name](seed, dt_s, vehicles)
    elif name in SIZED_SCENARIOS and leader_profile is None:
        scenario = SIZED_SCENARIOS[name](seed, dt_s, vehicles)
    else:
        scenario = _make_scenario(name, seed, dt_s, leader_profile)
    if road is not None:
        spec = road_spec(road)
        if scenario.scene is None:
            scenario.scene = SceneSpec(spec)
        else:
            scenario.scene = dataclasses.replace(scenario.scene, road=spec)
    return scenario


def _make_scenario(
    name: str, seed: int, dt_s: float, leader_profile: str | Path | None
) -> Scenario:
    if leader_profile is not None:
        profile = read_speed_profile(leader_profile)
        leader = TraceLeader(profile.t_s, profile.v_mps)
        warning = profile.warning()
        return Scenario(
            "leader-profile", leader, leader.duration_s, float(profile.v_mps[0]),
            warnings=[] if warning is None else [warning],
        )  # fmt: skip
    try:
        factory = SCENARIOS[name]
    except KeyError:
        known = ", ".join(scenario_names())
        raise ConfigError(f"unknown scenario {name!r} (known: {known})") from None
    return factory(seed, dt_s)
