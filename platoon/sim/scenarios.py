"""Scenario registry: the leader's motion, the default duration and the initial state.

- ``paper-idm``: the paper's target (IDM): accelerates to 20 km/h, set speed 25 km/h at 25 s, then
  stops behind a virtual obstacle placed 40 m ahead at 50 s (facts.md: v0 = 5.6 then 6.9 m/s).
- ``urban``: a seeded, human-like stop-and-go city drive: IDM between traffic lights 100-350 m
  apart, 70 % of them red for 5-25 s from when the driver sees them (100 m), set speed
  30-60 km/h, changing at each light.
- ``sinusoid``: Plexe's canonical test, 100 km/h +- 10 km/h at 0.2 Hz, from 5 s on.
- ``braking``: cruise at 100 km/h, then the leader brakes at 8 m/s^2 to a stop at 10 s.
- a replayed trace (``--leader-profile CSV``) replaces the scenario's leader: replayed as a
  smooth motion through its samples (``TraceLeader``), small holes filled (``read_speed_profile``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from platoon.errors import ConfigError
from platoon.sim.profiles import (
    BrakingLeader,
    IdmLeader,
    Leader,
    RedLight,
    SinusoidLeader,
    TimedStop,
    TraceLeader,
    read_speed_profile,
)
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


SCENARIOS: dict[str, Callable[[int, float], Scenario]] = {
    "paper-idm": paper_idm,
    "urban": urban,
    "sinusoid": sinusoid,
    "braking": braking,
}


def make_scenario(
    name: str, seed: int, dt_s: float, leader_profile: str | Path | None = None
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
        known = ", ".join(sorted(SCENARIOS))
        raise ConfigError(f"unknown scenario {name!r} (known: {known})") from None
    return factory(seed, dt_s)
