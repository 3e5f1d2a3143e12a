"""What a simulated run tells a watcher (a dashboard, a recorder) besides the agents' own
telemetry: the run's settings and the world's events, on Zenoh keys under the simulator's
``platoon/<p>/sim/**`` (which the router's ACL lets only the simulator write).

``run_key``: the settings (JSON object, :func:`run_settings`, the recording's ``/run`` too),
published at the start and again every second, so that a watcher that joins late learns them.
``events_key``: each world event as it happens (``platoon.sim.outputs.records.Event`` as JSON,
the summary's events; ``EVENT_ENCODER`` writes and ``EVENT_DECODER`` reads them).
"""

from __future__ import annotations

from typing import Literal

import msgspec

from platoon.sim.config import SimConfig, run_duration_s
from platoon.sim.outputs.records import Event
from platoon.sim.outputs.run_mcap import RunSettings
from platoon.sim.scene.scenarios import Scenario

EVENT_ENCODER = msgspec.json.Encoder()
EVENT_DECODER = msgspec.json.Decoder(Event)
RUN_REPUBLISH_S = 1.0


def run_key(platoon: str) -> str:
    return f"platoon/{platoon}/sim/run"


def events_key(platoon: str) -> str:
    return f"platoon/{platoon}/sim/events"


def run_settings(
    config: SimConfig,
    scenario: Scenario,
    backend: Literal["process", "inproc"],
    realtime: bool = False,
    pace: float | None = None,
    run_id: str | None = None,
) -> RunSettings:
    """The run's settings as its recording and its watchers show them (SI units); the
    scenario is the one run (a replayed leader profile's own name)."""
    up, v2v = config.control.upper, config.v2v
    return RunSettings(
        scenario=scenario.name, controller=up.controller, headway_s=up.headway_s,
        standstill_m=up.standstill_m, vehicles=config.vehicles, latency_ms=v2v.latency_ms,
        jitter_ms=v2v.jitter_ms, loss=v2v.loss, bsm_hz=v2v.bsm_hz, seed=config.seed,
        platoon=config.platoon, backend=backend, dt_s=config.control.dt_s,
        duration_s=run_duration_s(config, scenario), realtime=realtime, pace=pace,
        run_id=run_id,
    )  # fmt: skip
