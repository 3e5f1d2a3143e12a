"""A run's per-step record and result, shared by both backends."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from platoon.sim.config import SimConfig
from platoon.sim.scenarios import Scenario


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
    length_m: float


@dataclass
class RunResult:
    config: SimConfig
    scenario: Scenario
    trace: Trace
    collision: bool
    events: list[dict[str, object]]
    v2v: dict[str, object]
    wall_s: float
    steps: int
    timing: dict[str, object] = field(default_factory=dict)
    # Per follower, the sensor input its agent rejected, by reason (the agents' reports).
    inputs_rejected: dict[int, dict[str, int]] = field(default_factory=dict)
    # Per follower, on a road with lanes: how its target choice scored (``surround.Surroundings``).
    perception: list[dict[str, Any]] = field(default_factory=list)
    # The bird's-eye record of a road with lanes (every 0.5 s), for the figure.
    birdseye: dict[str, Any] = field(default_factory=dict)
