"""A run's per-step record and result, shared by both backends."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from platoon.sim.config import SimConfig
from platoon.sim.outputs.energy import VehicleEnergy
from platoon.sim.outputs.records import Event, LinkSummary, ManeuverRecord, PerceptionSummary
from platoon.sim.scene.scenarios import Scenario
from platoon.v2v.neighbours import V2vSummary

if TYPE_CHECKING:  # (metrics imports this module)
    from platoon.sim.outputs.metrics import MotionStats


@dataclass
class Trace:
    """Per-step, per-vehicle time series (rows: steps, columns: vehicles; vehicle 0 leads)."""

    t_s: np.ndarray
    x_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray
    a_des_mps2: np.ndarray
    throttle: np.ndarray
    brake_mps2: np.ndarray
    gap_m: np.ndarray  # NaN for the leader
    mode: np.ndarray  # platoon.agent.can_io.MODE_CODES
    lengths_m: tuple[float, ...]  # each vehicle's


@dataclass
class RunResult:
    config: SimConfig
    scenario: Scenario
    # The whole per-step record, read back from the record's chunk files at the end of the
    # run when it was asked for (``RecordOptions.keep_trace``: tests, analysis, short runs);
    # None otherwise (``platoon-sim``: the summary comes from ``stats``, memory stays flat).
    trace: Trace | None
    collision: bool
    events: list[Event]
    v2v: V2vSummary
    wall_s: float
    steps: int
    stats: MotionStats  # the summary's motion keys, accumulated as the record streamed
    # A real-time run's loops (the summary's deadline_miss_ratio, loop_jitter_ms_p99).
    timing: dict[str, float | None] = field(default_factory=dict)
    # Per follower, the sensor input its agent rejected, by reason (the agents' reports).
    inputs_rejected: dict[int, dict[str, int]] = field(default_factory=dict)
    # Per follower, on a road with lanes: how its target choice scored (``surround.Surroundings``).
    perception: list[PerceptionSummary] = field(default_factory=list)
    # Per follower: the headway held and the TTC layer's time (``World.link_summary``).
    links: list[LinkSummary] = field(default_factory=list)
    # The bird's-eye record of a road with lanes (every 0.5 s), for the figure.
    birdseye: dict[str, Any] = field(default_factory=dict)
    # With a run folder: the figure's decimated copy of the plotted columns (``t_s`` and
    # (steps, vehicles) arrays of v_mps, a_mps2, spacing_error_m, time_headway_s).
    figure: dict[str, np.ndarray] = field(default_factory=dict)
    # The closing speed at the collision (``World.collision_speed_mps``); None without one.
    collision_speed_mps: float | None = None
    # The platoon protocol's maneuvers and the platoons at the end (``world.maneuvers``;
    # without the protocol: none, and the one platoon of every vehicle).
    maneuvers: list[ManeuverRecord] = field(default_factory=list)
    formation: list[list[int]] = field(default_factory=list)
    formation_on_road: bool | None = None  # (``Summary.formation_on_road``; None: not judged)
    energy: list[VehicleEnergy] = field(default_factory=list)  # (``outputs.energy``)
