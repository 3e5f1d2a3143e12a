"""The run's records as typed Structs: its events, each follower's link and perception, the
summary's per-follower metrics, and the run summary itself (DESIGN.md, "Run summary").

The summary's JSON (``platoon-sim --json``, ``summary.json``) is an interface: its keys, their
order and the JSON shape are these Structs' fields, in order. A field that only some records
carry (a target switch's ``latency_s``, an AEB stage's ``ttc_s``, a mode change's ``reason``;
the summary's ``leader_profile`` and ``warnings``) defaults to ``UNSET`` and is left out of the
JSON when unset; one that is set to None is written as null (a target switch whose latency is
not known).
"""

from __future__ import annotations

import json

import msgspec
from msgspec import UNSET, UnsetType

from platoon.sim.outputs.energy import VehicleEnergy
from platoon.v2v.neighbours import V2vSummary


class Event(msgspec.Struct, omit_defaults=True):
    """Something that happened in the run (the summary's ``events``, the recording's
    ``/events``, the watchers' ``platoon/<p>/sim/events``): at ``t_s`` (simulated, s) to
    ``vehicle`` (-1: the run as a whole), of ``kind`` (mode, target, fault, takeover, aeb,
    headway, emergency, collision, interrupted, ...), said in ``detail``.

    Not frozen: a target switch made before the truth changed learns its (negative)
    ``latency_s`` when the truth catches up (``platoon.sim.world.surround``)."""

    t_s: float
    vehicle: int
    kind: str
    detail: str
    # ``target``: the time since the truth changed to the object chosen (None: not lately).
    latency_s: float | UnsetType | None = UNSET
    # ``aeb``: the time to collision its radar read (None: not closing, or nothing ahead).
    ttc_s: float | UnsetType | None = UNSET
    # ``mode``: why the agent changed mode (``platoon.agent.can_io.LINK_REASONS``).
    reason: str | UnsetType = UNSET


class HeadwayHeld(msgspec.Struct, frozen=True):
    """The time headway a follower held over the run (s): least, time mean, greatest."""

    min: float
    mean: float
    max: float


class LinkSummary(msgspec.Struct, frozen=True):
    """Per follower (``World.link_summary``): the headway it held, and for how long (s) its
    agent held it wider than asked and its TTC layer acted; what bound the headway held
    (``platoon.agent.can_io.LINK_BOUNDS``: the one asked for, the link's string-stable floor,
    the safety model's braking headway), for how long each (s, only those that did), and the
    one that bound it longest."""

    vehicle: int
    headway_held_s: HeadwayHeld
    widened_s: float
    emergency_s: float
    bound: str = "asked"
    bound_s: dict[str, float] = {}


class PerceptionSummary(msgspec.Struct, frozen=True):
    """Per follower, on a road with lanes (``Surroundings.summary``): how its choice of the
    in-lane target scored over its radar's ``frames`` (right / frames; wrong: another object;
    missed: none where there was one), and its baselines' (``baseline``: the naive straight
    window, ``yaw_rate``: the path the yaw rate predicts); the least gap to the vehicle truly
    ahead in its lane (None: never one), and the share of scans without either lane line."""

    index: int
    frames: int
    accuracy: float | None
    wrong: int
    missed: int
    baseline_accuracy: float | None
    baseline_wrong: int
    baseline_missed: int
    yaw_rate_accuracy: float | None
    yaw_rate_wrong: int
    yaw_rate_missed: int
    min_gap_ahead_m: float | None
    both_lines_missing_ratio: float


class FollowerMetrics(msgspec.Struct, frozen=True):
    """Per follower ``index``, over the whole run (``platoon.sim.outputs.metrics``): the
    spacing error's RMS and peak, the time-gap error's RMS (None: never at 2 m/s or more), the
    peak acceleration, the least gap, and the ride's RMS acceleration and jerk."""

    index: int
    rms_spacing_error_m: float
    max_abs_spacing_error_m: float
    rms_time_gap_error_s: float | None
    max_abs_accel_mps2: float
    min_gap_m: float
    rms_accel_mps2: float
    rms_jerk_mps3: float


class InputsSummary(msgspec.Struct, frozen=True):
    """The sensor input the followers' agents rejected: in total, by reason, and by vehicle
    (its id as text, the JSON object's key), only the reasons that happened."""

    rejected: int
    rejected_by_reason: dict[str, int]
    rejected_by_vehicle: dict[str, dict[str, int]]


class Timing(msgspec.Struct, frozen=True):
    """The run's wall clock: seconds, simulated over wall time, vehicle steps per second;
    a real-time run's deadline misses and loop jitter (None in lockstep)."""

    wall_s: float
    realtime_factor: float | None
    vehicle_steps_per_s: float | None
    deadline_miss_ratio: float | None
    loop_jitter_ms_p99: float | None


class ManeuverRecord(msgspec.Struct):
    """One maneuver of the run (the summary's ``maneuvers``), as the protocol's messages on
    the air tell it (``platoon.sim.world.maneuvers``): ``kind`` (join, leave, split, merge),
    the ``vehicle`` that asked, ``position`` (the index it takes in the formation: a join, a
    merge's first car; or had: a leave, a split; None if no plan was made), when it was
    asked and ended (s), and how: ``done``, ``aborted`` or ``rejected`` (``pending``: not
    ended when the run did), with the ``reason`` of an abort or a rejection."""

    kind: str
    vehicle: int
    position: int | None
    requested_s: float
    done_s: float | None = None
    duration_s: float | None = None
    result: str = "pending"
    reason: str = ""
    # Whether the maneuver was string stable: the car that opened or closed a gap for it (the
    # one behind a joiner, behind a leaver, a split's or merge's head) and those behind it in
    # its formation each braked and accelerated, at their peaks from the request to done, no
    # harder than the car ahead (within ``world.maneuvers.MANEUVER_STABLE_TOL_MPS2``); None:
    # not done, or no car behind the joiner (a join at the tail).
    string_stable: bool | None = None


class Summary(msgspec.Struct, frozen=True):
    """The run summary (DESIGN.md), SI units; ``summary_json`` writes it."""

    scenario: str
    leader: str
    controller: str
    headway_s: float
    vehicles: int
    backend: str
    seed: int
    sim_s: float
    collision: bool
    collision_speed_mps: float | None
    min_gap_m: float
    min_ttc_s: float | None
    string_stable: bool
    amplification_l2_accel: list[float]
    amplification_peak_spacing_error: list[float]
    followers: list[FollowerMetrics]
    v2v: V2vSummary
    inputs: InputsSummary
    perception: list[PerceptionSummary]
    links: list[LinkSummary]
    headway_held_max_s: float
    promises_given_up: list[str]
    timing: Timing
    events: list[Event]
    scenario_events: dict[str, float]
    maneuvers: list[ManeuverRecord]
    formation: list[list[int]]  # the platoons at the end, each front to back
    # Every vehicle's energy (``platoon.sim.outputs.energy``), front to back.
    energy: list[VehicleEnergy]
    # The protocol on a road with lanes: whether at the end every member's predecessor in its
    # formation is the platoon car nearest ahead of it in its lane.
    formation_on_road: bool | UnsetType = UNSET
    leader_profile: str | UnsetType = UNSET  # with --leader-profile
    warnings: list[str] | UnsetType = UNSET  # what was repaired in a recorded leader trace


def summary_json(summary: Summary, indent: int | None = None) -> str:
    """The summary's JSON text, as ``--json`` prints it and ``summary.json`` holds it.

    Written by ``json.dumps`` of the Structs' builtins, not by ``msgspec.json``: an
    amplification ratio over a zero norm is infinite and the summary has always written it as
    ``Infinity``, which msgspec would turn into null."""
    return json.dumps(msgspec.to_builtins(summary), indent=indent)
