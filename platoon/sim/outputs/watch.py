"""What a simulated run tells a watcher (a dashboard, a recorder) besides the agents' own
telemetry: the run's settings and the world's events, on Zenoh keys under the simulator's
``platoon/<p>/sim/**`` (which the router's ACL lets only the simulator write).

``run_key``: the settings (JSON object, :func:`run_settings`), published at the start and
again every second, so that a watcher that joins late learns them too. ``events_key``: each
world event as it happens (``platoon.sim.outputs.records.Event`` as JSON, the summary's
events; ``EVENT_ENCODER`` writes and ``EVENT_DECODER`` reads them).
"""

from __future__ import annotations

from typing import Any

import msgspec

from platoon.sim.config import SimConfig
from platoon.sim.outputs.records import Event

EVENT_ENCODER = msgspec.json.Encoder()
EVENT_DECODER = msgspec.json.Decoder(Event)
RUN_REPUBLISH_S = 1.0


def run_key(platoon: str) -> str:
    return f"platoon/{platoon}/sim/run"


def events_key(platoon: str) -> str:
    return f"platoon/{platoon}/sim/events"


def run_settings(
    config: SimConfig, backend: str, duration_s: float, **extra: Any
) -> dict[str, Any]:
    """The run's settings as a watcher shows them (SI units)."""
    up = config.control.upper
    return {
        "scenario": config.scenario,
        "controller": up.controller,
        "headway_s": up.headway_s,
        "standstill_m": up.standstill_m,
        "vehicles": config.vehicles,
        "latency_ms": config.v2v.latency_ms,
        "loss": config.v2v.loss,
        "seed": config.seed,
        "platoon": config.platoon,
        "backend": backend,
        "dt_s": config.control.dt_s,
        "duration_s": duration_s,
        **extra,
    }
