"""The dashboard's frame: one columnar snapshot of the platoon, the same for a live platoon
(``platoon.dashboard.live``) and a recording (``platoon.dashboard.replay``).

A source hands the frame builder a :class:`Snapshot`: the newest :class:`VehicleRow` per
vehicle (the recording's ``platoon.VehicleState`` fields, plus what only a live agent says),
the run's settings, the recent events and each vehicle's RMS acceleration over the last
``STABILITY_WINDOW_S``. :func:`build_frame` turns it into columns (one list per field, one
entry per vehicle in platoon order), which the page draws and ``GET /api/state`` returns
row by row (:func:`state_view`).

String stability, live: a follower's RMS acceleration over the last 20 s divided by its
predecessor's over the same window (the summary's ``amplification_l2_accel``, on a rolling
window); at most 1 for every follower is a string-stable platoon.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import msgspec

from platoon.sim.outputs.records import Event
from platoon.sim.outputs.run_mcap import VehicleStateBase

STABILITY_WINDOW_S = 20.0
EVENTS_PER_FRAME = 50  # the newest events ride along every frame (a dropped frame loses none)

FRAME_ENCODER = msgspec.json.Encoder()


class VehicleRow(VehicleStateBase, frozen=True):
    """One vehicle's newest state: the recording's ``platoon.VehicleState`` fields but the
    pedals (``VehicleStateBase``), then what only a live agent says."""

    bsm_age_ms: float | None = None
    v2v_loss_ratio: float | None = None
    stamp_ns: int = 0  # the agent's wall clock when it sent this (0: not known, a recording)
    alive: bool = True  # its liveliness token is there (live) / it is in the recording
    # The platoon protocol, as the agent says (``platoon.agent.protocol.Telemetry``): its
    # formation's id, the car it follows, its part in a maneuver, the room it holds.
    platoon: int | None = None
    predecessor: int | None = None
    maneuver: str | None = None
    gap_extra_m: float = 0.0


class LoggedEvent(Event, kw_only=True):
    """An event as the page's log holds it: the run's ``Event`` and its number in the log
    (``seq``, rising; the page shows each once, and starts over when it falls)."""

    seq: int

    @classmethod
    def of(cls, event: Event, seq: int) -> LoggedEvent:
        return cls(**msgspec.structs.asdict(event), seq=seq)


# The frame's per-vehicle columns, in this order; ``id`` is VehicleRow.vehicle, ``veh_t_s``
# its t_s and ``agent_stamp_ns`` its stamp_ns (the frame's own ``t_s`` is the newest of them,
# its ``stamp_ns`` the server's clock).
COLUMNS = (
    "id", "index", "mode", "veh_t_s", "x_m", "v_mps", "a_mps2", "a_des_mps2", "gap_m",
    "desired_gap_m", "spacing_error_m", "time_headway_s", "ttc_s", "bsm_age_ms",
    "v2v_loss_ratio", "agent_stamp_ns", "alive", "platoon", "predecessor", "maneuver",
    "gap_extra_m",
)  # fmt: skip
_ATTR = {"id": "vehicle", "agent_stamp_ns": "stamp_ns", "veh_t_s": "t_s"}
# What GET /api/state gives per vehicle (the list), from the same columns.
STATE_FIELDS = (
    "id", "index", "mode", "v_mps", "a_mps2", "a_des_mps2", "gap_m", "desired_gap_m",
    "spacing_error_m", "time_headway_s", "ttc_s", "bsm_age_ms", "v2v_loss_ratio", "platoon",
    "predecessor", "maneuver", "gap_extra_m",
)  # fmt: skip


@dataclass
class Snapshot:
    rows: list[VehicleRow]
    run: dict[str, Any] | None = None
    events: list[LoggedEvent] = field(default_factory=list)
    rms_accel_mps2: dict[int, float | None] = field(default_factory=dict)  # by vehicle id
    status: dict[str, Any] = field(default_factory=dict)
    epoch: int = 0  # changes when the timeline jumps (a replay's seek): the page starts over


class AccelWindow:
    """A vehicle's recent accelerations (t_s, a) for the rolling RMS: bounded in length, so
    memory stays flat however long the platoon drives."""

    def __init__(self, maxlen: int = 2048) -> None:
        self._samples: deque[tuple[float, float]] = deque(maxlen=maxlen)

    def add(self, t_s: float, a_mps2: float) -> None:
        if self._samples and t_s <= self._samples[-1][0]:
            if t_s < self._samples[-1][0]:  # the clock went back (a new run): start over
                self._samples.clear()
            else:
                return
        self._samples.append((t_s, a_mps2))

    def rms(self, t_end_s: float, window_s: float = STABILITY_WINDOW_S) -> float | None:
        """sqrt(mean a^2) over the samples in (t_end - window, t_end]; None without any."""
        total = 0.0
        count = 0
        start = t_end_s - window_s
        for t, a in reversed(self._samples):
            if t <= start:
                break
            if t <= t_end_s:
                total += a * a
                count += 1
        return math.sqrt(total / count) if count else None


def predecessor_of(
    named: int | None, platoon: int | None, index: int, by_index: dict[int, int]
) -> int | None:
    """The vehicle a car follows: the one it names in the platoon protocol (none for a head,
    which names none but is in a platoon), else the one a place ahead by index."""
    if named is not None or platoon is not None:
        return named
    return by_index.get(index - 1)


def rms_ratios(rows: list[VehicleRow], rms: dict[int, float | None]) -> list[float | None]:
    """Per row: its RMS acceleration over its predecessor's (the car it names, or the row one
    place ahead in the platoon); None for the leader, or while either is unknown or the
    predecessor's is 0."""
    by_index = {r.index: r.vehicle for r in rows}
    out: list[float | None] = []
    for r in rows:
        pred = predecessor_of(r.predecessor, r.platoon, r.index, by_index)
        own = rms.get(r.vehicle)
        ahead = None if pred is None else rms.get(pred)
        out.append(None if own is None or not ahead else own / ahead)
    return out


def _finite(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def build_frame(snap: Snapshot, seq: int, stamp_ns: int, source: str) -> dict[str, Any]:
    """The columnar frame (JSON-ready; NaN and infinities as null)."""
    rows = sorted(snap.rows, key=lambda r: r.index)
    frame: dict[str, Any] = {
        "type": "frame",
        "seq": seq,
        "stamp_ns": stamp_ns,  # the server's wall clock when it built this frame
        "source": source,
        "epoch": snap.epoch,
        "t_s": max((r.t_s for r in rows), default=None),
        "run": snap.run,
        "status": snap.status,
        "events": snap.events[-EVENTS_PER_FRAME:],
    }
    for name in COLUMNS:
        frame[name] = [_finite(getattr(r, _ATTR.get(name, name))) for r in rows]
    frame["rms_accel_mps2"] = [_finite(snap.rms_accel_mps2.get(r.vehicle)) for r in rows]
    frame["rms_accel_ratio"] = [_finite(x) for x in rms_ratios(rows, snap.rms_accel_mps2)]
    return frame


def state_view(frame: dict[str, Any]) -> dict[str, Any]:
    """``GET /api/state``: the frame's vehicles row by row, with the run's settings."""
    n = len(frame["id"])
    vehicles = []
    for j in range(n):
        row = {name: frame[name][j] for name in STATE_FIELDS}
        row["rms_accel_ratio"] = frame["rms_accel_ratio"][j]
        row["alive"] = frame["alive"][j]
        vehicles.append(row)
    return {
        "seq": frame["seq"],
        "t_s": frame["t_s"],
        "source": frame["source"],
        "run": frame["run"],
        "status": frame["status"],
        "vehicles": vehicles,
    }
