"""A run.mcap in the layout ``platoon-sim --out`` writes (the contract the replay reads), made
with the ``mcap`` library from a real in-process run's time series, for the replay's tests
until the recorder is on this branch. JSON messages on JSON-schema channels:
``/veh/<id>/state`` (platoon.VehicleState, one per row and vehicle, log time = simulated ns),
``/veh/<id>/bsm`` (platoon.Bsm), ``/events`` (platoon.Event), ``/run`` (platoon.Run).
``legacy``: the state's speed and acceleration under the names recordings made before they
took the trace's had (``speed_mps``, ``accel_mps2``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.writer import Writer

from platoon.agent.can_io import MODE_NAMES
from platoon.agent.spacing import desired_gap_m, time_to_collision_s
from platoon.sim.outputs.records import Event

NUMBER_OR_NULL = {"type": ["number", "null"]}
SCHEMAS: dict[str, dict[str, Any]] = {
    "platoon.VehicleState": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "properties": {
            "t_s": {"type": "number"}, "vehicle": {"type": "integer"},
            "index": {"type": "integer"}, "mode": {"type": "string"},
            "x_m": {"type": "number"}, "v_mps": {"type": "number"},
            "a_mps2": {"type": "number"}, "a_des_mps2": {"type": "number"},
            "gap_m": NUMBER_OR_NULL, "desired_gap_m": NUMBER_OR_NULL,
            "spacing_error_m": NUMBER_OR_NULL, "time_headway_s": NUMBER_OR_NULL,
            "ttc_s": NUMBER_OR_NULL,
        },
        "required": ["t_s", "vehicle", "index", "mode", "x_m", "v_mps", "a_mps2"],
    },
    "platoon.Bsm": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "properties": {
            "t_s": {"type": "number"}, "vehicle": {"type": "integer"},
            "x_m": {"type": "number"}, "speed_mps": {"type": "number"},
            "accel_mps2": {"type": "number"},
        },
    },
    "platoon.Event": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "properties": {
            "t_s": {"type": "number"}, "vehicle": {"type": "integer"},
            "kind": {"type": "string"}, "detail": {"type": "string"},
        },
    },
    "platoon.Run": {"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object"},
}  # fmt: skip


def _legacy_state() -> dict[str, Any]:
    """The state's schema under its older names."""
    old = {"v_mps": "speed_mps", "a_mps2": "accel_mps2"}
    schema = SCHEMAS["platoon.VehicleState"]
    return {
        **schema,
        "properties": {old.get(k, k): v for k, v in schema["properties"].items()},
        "required": [old.get(k, k) for k in schema["required"]],
    }


def _opt(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_run_mcap(
    path: Path,
    series: dict[str, np.ndarray],
    run: dict[str, Any],
    events: list[Event],
    standstill_m: float,
    bsm_every: int = 10,
    legacy: bool = False,
) -> dict[int, int]:
    """Write ``series`` (``platoon.sim.outputs.artifacts.trace_series``) as run.mcap; returns the
    number of state messages per vehicle."""
    steps, n = series["x_m"].shape
    h = float(run["headway_s"])
    v_name, a_name = ("speed_mps", "accel_mps2") if legacy else ("v_mps", "a_mps2")
    counts = dict.fromkeys(range(n), 0)
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="tests/dashboard/recording.py")
        schemas = SCHEMAS if not legacy else {**SCHEMAS, "platoon.VehicleState": _legacy_state()}
        ids = {
            name: w.register_schema(name, "jsonschema", json.dumps(s).encode())
            for name, s in schemas.items()
        }
        run_ch = w.register_channel("/run", "json", ids["platoon.Run"])
        ev_ch = w.register_channel("/events", "json", ids["platoon.Event"])
        state_ch = {
            i: w.register_channel(f"/veh/{i}/state", "json", ids["platoon.VehicleState"])
            for i in range(n)
        }
        bsm_ch = {
            i: w.register_channel(f"/veh/{i}/bsm", "json", ids["platoon.Bsm"]) for i in range(n)
        }
        w.add_message(run_ch, 0, json.dumps(run).encode(), 0)
        pending = sorted(events, key=lambda e: e.t_s)
        for k in range(steps):
            t = float(series["t_s"][k])
            ns = round(t * 1e9)
            while pending and pending[0].t_s <= t:
                w.add_message(ev_ch, ns, msgspec.json.encode(pending.pop(0)), ns)
            for i in range(n):
                v = float(series["v_mps"][k, i])
                gap = _opt(series["gap_m"][k, i]) if i > 0 else None
                ttc = None
                if gap is not None:
                    ttc = time_to_collision_s(gap, v, float(series["v_mps"][k, i - 1]))
                msg = {
                    "t_s": t, "vehicle": i, "index": i,
                    "mode": MODE_NAMES.get(int(series["mode"][k, i]), "safe-stop"),
                    "x_m": float(series["x_m"][k, i]), v_name: v,
                    a_name: float(series["a_mps2"][k, i]),
                    "a_des_mps2": float(series["a_des_mps2"][k, i]),
                    "gap_m": gap,
                    "desired_gap_m": None if i == 0 else desired_gap_m(v, h, standstill_m),
                    "spacing_error_m": None if i == 0 else _opt(series["spacing_error_m"][k, i]),
                    "time_headway_s": None if i == 0 else _opt(series["time_headway_s"][k, i]),
                    "ttc_s": ttc,
                }  # fmt: skip
                w.add_message(state_ch[i], ns, json.dumps(msg).encode(), ns)
                counts[i] += 1
                if k % bsm_every == 0:
                    bsm = {
                        "t_s": t, "vehicle": i,
                        "x_m": msg["x_m"], "speed_mps": v, "accel_mps2": msg[a_name],
                    }  # fmt: skip
                    w.add_message(bsm_ch[i], ns, json.dumps(bsm).encode(), ns)
        w.finish()
    return counts
