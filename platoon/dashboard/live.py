"""The live source: the dashboard joins the platoon's Zenoh network like any client and keeps
the newest of everything it hears.

Subscriptions (DESIGN.md keys): every agent's telemetry ``platoon/<p>/veh/*/state``
(``platoon.agent.protocol.Telemetry``; an agent builds it only while somebody subscribes),
the members' liveliness ``platoon/<p>/member/*``, the simulator's liveliness token, and the
simulator's events and run settings (``platoon.sim.outputs.watch``). It never publishes anything and
declares no token: a read-only watcher, which the router's ACL admits as CN ``dashboard``.

The callbacks only decode and store (the newest telemetry per vehicle, its acceleration into
a bounded window, an event into a bounded log); :meth:`LiveSource.snapshot`, called by the
frame task, does the rest: time to collision from the predecessor's speed, and an event for
V2V messages an agent newly rejected, by reason.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from typing import Any

import msgspec
import zenoh

from platoon.agent.protocol import TELEMETRY_DECODER, Telemetry, state_key
from platoon.agent.spacing import time_to_collision_s
from platoon.dashboard.frame import AccelWindow, LoggedEvent, Snapshot, VehicleRow, predecessor_of
from platoon.sim.backends.can_transport import world_key
from platoon.sim.outputs.records import Event
from platoon.sim.outputs.watch import EVENT_DECODER, events_key, run_key
from platoon.v2v.link import member_key

EVENT_LOG = 500  # events kept (the page shows the newest; memory stays flat)
STALE_S = 2.0  # a vehicle silent this long (wall clock) is shown as not alive


class LiveSource:
    def __init__(self, session: zenoh.Session, platoon: str) -> None:
        self.platoon = platoon
        self._session = session
        self._lock = threading.Lock()
        self._newest: dict[int, tuple[Telemetry, float]] = {}  # (telemetry, arrival monotonic)
        self._accel: dict[int, AccelWindow] = {}
        self._members: set[int] = set()
        self._world = False
        self._events: deque[LoggedEvent] = deque(maxlen=EVENT_LOG)
        self._seq = 0
        self._rejected: dict[int, dict[str, int]] = {}
        self._run: dict[str, Any] | None = None
        self._received = 0
        live = session.liveliness()
        self._decls: list[Any] = [
            session.declare_subscriber(state_key(platoon, "*"), self._on_state),
            session.declare_subscriber(events_key(platoon), self._on_event),
            session.declare_subscriber(run_key(platoon), self._on_run),
            live.declare_subscriber(member_key(platoon, "*"), self._on_member, history=True),
            live.declare_subscriber(world_key(platoon), self._on_world, history=True),
        ]

    # -- callbacks: decode and store -----------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            tel = TELEMETRY_DECODER.decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        with self._lock:
            self._newest[tel.vehicle] = (tel, time.monotonic())
            self._accel.setdefault(tel.vehicle, AccelWindow()).add(tel.t_s, tel.a_mps2)
            self._received += 1

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            ev = EVENT_DECODER.decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        with self._lock:
            self._add_event(ev)

    def _on_run(self, sample: zenoh.Sample) -> None:
        try:
            run = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(run, dict):
            with self._lock:
                if self._run is not None and run.get("run_id") != self._run.get("run_id"):
                    self._new_run()
                self._run = run

    def _on_member(self, sample: zenoh.Sample) -> None:
        try:
            vid = int(str(sample.key_expr).rsplit("/", 1)[1])
        except ValueError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._members.add(vid)
            else:
                self._members.discard(vid)

    def _on_world(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._world = sample.kind == zenoh.SampleKind.PUT

    def _add_event(self, ev: Event) -> None:
        self._seq += 1
        self._events.append(LoggedEvent.of(ev, self._seq))

    def _new_run(self) -> None:
        """Another run on the same platoon name: what was shown of the last one goes."""
        self._newest.clear()
        self._accel.clear()
        self._rejected.clear()

    # -- the frame task's side ----------------------------------------------------------
    @property
    def received(self) -> int:
        return self._received

    def snapshot(self) -> Snapshot:
        now = time.monotonic()
        with self._lock:
            newest = dict(self._newest)
            members = set(self._members)
            run = self._run
            for tel, _ in newest.values():
                self._note_rejections(tel)
            events = list(self._events)
            t_end = max((tel.t_s for tel, _ in newest.values()), default=0.0)
            rms = {vid: w.rms(t_end) for vid, w in self._accel.items()}
            world = self._world
        index = {vid: (tel.index if tel.index is not None else vid) for vid, (tel, _) in
                 newest.items()}  # fmt: skip
        by_index = {i: vid for vid, i in index.items()}
        speed_of = {vid: tel.v_mps for vid, (tel, _) in newest.items()}
        rows = []
        for vid, (tel, arrived) in newest.items():
            pred = predecessor_of(tel.predecessor, tel.platoon, index[vid], by_index)
            ahead = None if pred is None else speed_of.get(pred)
            ttc = (
                None
                if tel.gap_m is None or ahead is None
                else time_to_collision_s(tel.gap_m, tel.v_mps, ahead)
            )
            rows.append(
                VehicleRow(
                    t_s=tel.t_s, vehicle=vid, index=index[vid], mode=tel.mode, x_m=tel.x_m,
                    v_mps=tel.v_mps, a_mps2=tel.a_mps2, a_des_mps2=tel.a_des_mps2,
                    gap_m=tel.gap_m, desired_gap_m=tel.desired_gap_m,
                    spacing_error_m=tel.spacing_error_m, time_headway_s=tel.time_headway_s,
                    ttc_s=ttc, bsm_age_ms=tel.bsm_age_ms, v2v_loss_ratio=tel.v2v_loss_ratio,
                    stamp_ns=tel.stamp_ns,
                    alive=vid in members and now - arrived < STALE_S,
                    platoon=tel.platoon, predecessor=tel.predecessor, maneuver=tel.maneuver,
                    gap_extra_m=tel.gap_extra_m,
                )
            )  # fmt: skip
        last = max((arrived for _, arrived in newest.values()), default=None)
        status = {
            "zenoh": "open",
            "world": world,
            "members": sorted(members),
            "data_age_s": None if last is None else round(now - last, 3),
        }
        return Snapshot(rows, run, events, rms, status)

    def _note_rejections(self, tel: Telemetry) -> None:
        """An event for each reason whose count grew since the last frame (under the lock)."""
        old = self._rejected.get(tel.vehicle, {})
        for reason, count in sorted(tel.v2v_rejected.items()):
            grew = count - old.get(reason, 0)
            if grew > 0:
                self._add_event(
                    Event(
                        round(tel.t_s, 3), tel.vehicle, "v2v-rejected",
                        f"{reason}: {grew} more ({count} in all)",
                    )
                )  # fmt: skip
        self._rejected[tel.vehicle] = dict(tel.v2v_rejected)

    def close(self) -> None:
        for decl in self._decls:
            with contextlib.suppress(zenoh.ZError):
                decl.undeclare()
