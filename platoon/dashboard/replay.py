"""The replay source: a finished run's ``run.mcap`` served on the live page, with play, pause,
speed and a time slider.

What it reads (the layout ``platoon-sim --out`` writes; JSON messages, JSON-schema channels):

- ``/veh/<id>/state`` (``platoon.VehicleState``): one message per time-series row and vehicle,
  log time = simulated time in ns; the fields of :class:`~platoon.dashboard.frame.VehicleRow`
  up to ``ttc_s``. Deprecated, still read: a recording made before the state took the trace's
  names has ``speed_mps`` and ``accel_mps2`` for ``v_mps`` and ``a_mps2`` (``LEGACY_NAMES``);
- ``/veh/<id>/bsm`` (``platoon.Bsm``): the BSMs as a receiver decodes them (the BSM age a
  follower had is the time since its predecessor's newest one was made);
- ``/events`` (``platoon.Event``) and ``/run`` (``platoon.Run``: the settings, once).

The file is read record by record (``mcap``'s stream reader), so a recording cut short by a
kill reads up to its last whole chunk. The playback clock is a :class:`ReplayClock`; each
frame looks up every vehicle's row at the clock's time (a binary search).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from platoon.dashboard.frame import STABILITY_WINDOW_S, LoggedEvent, Snapshot, VehicleRow
from platoon.errors import InputError
from platoon.sim.outputs.records import Event

RUN_MCAP = "run.mcap"
_DECODER = msgspec.json.Decoder(dict[str, Any])
NUMERIC = (
    "x_m", "v_mps", "a_mps2", "a_des_mps2", "gap_m", "desired_gap_m",
    "spacing_error_m", "time_headway_s", "ttc_s",
)  # fmt: skip
# A state's fields under the names recordings made before had (deprecated; read, never written).
LEGACY_NAMES = {"v_mps": "speed_mps", "a_mps2": "accel_mps2"}
SPEEDS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)


@dataclass
class VehicleTrack:
    """One vehicle's recorded rows as columns (sorted by time)."""

    vehicle: int
    index: int
    t_s: np.ndarray
    columns: dict[str, np.ndarray]
    modes: list[str]
    bsm_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # arrival (log) time
    bsm_gen_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # generation time


@dataclass
class Recording:
    tracks: dict[int, VehicleTrack]
    events: list[LoggedEvent]
    run: dict[str, Any] | None
    t0_s: float
    t1_s: float
    truncated: bool  # the file ended before its footer (a run killed while recording)


def _num(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _field(msg: dict[str, Any], name: str) -> Any:
    """A state message's field ``name``, or the same under its older name (``LEGACY_NAMES``)."""
    if name in msg:
        return msg[name]
    old = LEGACY_NAMES.get(name)
    return None if old is None else msg.get(old)


def read_recording(path: Path) -> Recording:
    """Read a run.mcap into columns (InputError, one line, if it is not one)."""
    channels: dict[int, Channel] = {}
    states: dict[int, list[dict[str, Any]]] = {}
    bsms: dict[int, list[tuple[float, float]]] = {}
    events: list[Event] = []
    run: dict[str, Any] | None = None
    truncated = False
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    with fh:
        try:
            for record in StreamReader(fh).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None or ch.message_encoding != "json":
                        continue
                    topic = ch.topic
                    msg = _DECODER.decode(record.data)
                    parts = topic.split("/")
                    if len(parts) == 4 and parts[1] == "veh" and parts[3] == "state":
                        states.setdefault(int(parts[2]), []).append(msg)
                    elif len(parts) == 4 and parts[1] == "veh" and parts[3] == "bsm":
                        # Its generation time: t_s (the recorder's), or the BSM's own field.
                        gen_us = msg.get("generation_time_us")
                        gen = msg.get("t_s") if gen_us is None else gen_us * 1e-6
                        if gen is not None:
                            bsms.setdefault(int(parts[2]), []).append(
                                (record.log_time * 1e-9, float(gen))
                            )
                    elif topic == "/events":
                        events.append(msgspec.convert(msg, Event))
                    elif topic == "/run":
                        run = msg
        except McapError as exc:
            if not states:
                raise InputError(f"{path}: not a readable MCAP file ({exc})") from None
            truncated = True
        except EOFError:
            truncated = True
        except (
            ValueError,
            KeyError,
            TypeError,
            msgspec.DecodeError,
            msgspec.ValidationError,
        ) as exc:
            raise InputError(f"{path}: a message is not the recording's JSON ({exc})") from None
    if not states:
        raise InputError(f"{path}: no /veh/<id>/state messages (not a platoon-sim recording?)")
    tracks = {}
    for vid, msgs in states.items():
        msgs.sort(key=lambda m: m["t_s"])
        t = np.array([float(m["t_s"]) for m in msgs])
        cols = {name: np.array([_num(_field(m, name)) for m in msgs]) for name in NUMERIC}
        index = int(msgs[0].get("index", vid))
        track = VehicleTrack(vid, index, t, cols, [str(m.get("mode", "")) for m in msgs])
        tracks[vid] = track
    for vid, pairs in bsms.items():
        if vid in tracks:
            pairs.sort()
            arr = np.array(pairs)
            tracks[vid].bsm_t_s, tracks[vid].bsm_gen_s = arr[:, 0], arr[:, 1]
    events.sort(key=lambda e: e.t_s)
    logged = [LoggedEvent.of(ev, seq) for seq, ev in enumerate(events, start=1)]
    t0 = min(float(tr.t_s[0]) for tr in tracks.values())
    t1 = max(float(tr.t_s[-1]) for tr in tracks.values())
    return Recording(tracks, logged, run, t0, t1, truncated)


class ReplayClock:
    """Playback time: t = t_at_start + (clock() - wall_at_start) * speed while playing, held
    while paused, always within [t0, t1] (playing stops at the end)."""

    def __init__(
        self, t0_s: float, t1_s: float, speed: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.t0_s, self.t1_s = t0_s, t1_s
        self._clock = clock
        self._lock = threading.Lock()
        self.speed = speed
        self.playing = True
        self._t = t0_s
        self._wall = clock()
        self.epoch = 0

    def now(self) -> float:
        with self._lock:
            return self._now()

    def _now(self) -> float:
        if not self.playing:
            return self._t
        t = self._t + (self._clock() - self._wall) * self.speed
        if t >= self.t1_s:
            self._t, self.playing = self.t1_s, False
            return self.t1_s
        return t

    def _rebase(self) -> None:
        self._t = self._now()
        self._wall = self._clock()

    def play(self) -> None:
        with self._lock:
            self._rebase()
            if self._t >= self.t1_s:  # play at the end: from the start again
                self._t = self.t0_s
                self.epoch += 1
            self.playing = True

    def pause(self) -> None:
        with self._lock:
            self._rebase()
            self.playing = False

    def set_speed(self, speed: float) -> None:
        if not (math.isfinite(speed) and 0.0 < speed <= 1000.0):
            raise ValueError(f"speed must be within (0, 1000] (got {speed})")
        with self._lock:
            self._rebase()
            self.speed = speed

    def seek(self, t_s: float) -> None:
        if not math.isfinite(t_s):
            raise ValueError(f"not a time: {t_s}")
        with self._lock:
            self._rebase()
            self._t = min(max(t_s, self.t0_s), self.t1_s)
            self.epoch += 1

    def status(self) -> dict[str, Any]:
        with self._lock:
            t = self._now()
            return {
                "playing": self.playing, "speed": self.speed, "t_s": t,
                "t0_s": self.t0_s, "t1_s": self.t1_s, "epoch": self.epoch,
            }  # fmt: skip


def _rms(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


class ReplaySource:
    def __init__(self, run_dir: Path, speed: float = 1.0) -> None:
        self.run_dir = run_dir
        self.recording = rec = read_recording(run_dir / RUN_MCAP)
        self.clock = ReplayClock(rec.t0_s, rec.t1_s, speed)
        self._event_t = np.array([e.t_s for e in rec.events])
        self._by_index = {tr.index: tr for tr in rec.tracks.values()}

    def snapshot(self) -> Snapshot:
        st = self.clock.status()
        t = st["t_s"]
        rec = self.recording
        rows: list[VehicleRow] = []
        rms: dict[int, float | None] = {}
        for vid, tr in rec.tracks.items():
            j = int(np.searchsorted(tr.t_s, t, side="right")) - 1
            if j < 0:
                continue
            c = tr.columns

            def val(name: str, j: int = j, c: dict[str, np.ndarray] = c) -> float | None:
                x = float(c[name][j])
                return x if math.isfinite(x) else None

            rows.append(
                VehicleRow(
                    t_s=float(tr.t_s[j]), vehicle=vid, index=tr.index, mode=tr.modes[j],
                    x_m=float(c["x_m"][j]), v_mps=float(c["v_mps"][j]),
                    a_mps2=float(c["a_mps2"][j]), a_des_mps2=float(c["a_des_mps2"][j]),
                    gap_m=val("gap_m"), desired_gap_m=val("desired_gap_m"),
                    spacing_error_m=val("spacing_error_m"), time_headway_s=val("time_headway_s"),
                    ttc_s=val("ttc_s"), bsm_age_ms=self._bsm_age_ms(tr, t), alive=True,
                )
            )  # fmt: skip
            lo = int(np.searchsorted(tr.t_s, t - STABILITY_WINDOW_S, side="right"))
            rms[vid] = _rms(c["a_mps2"][lo : j + 1])
        shown = int(np.searchsorted(self._event_t, t, side="right"))
        status = {**st, "truncated": rec.truncated, "run_dir": self.run_dir.name}
        return Snapshot(rows, rec.run, rec.events[:shown], rms, status, epoch=st["epoch"])

    def _bsm_age_ms(self, tr: VehicleTrack, t: float) -> float | None:
        """How old the predecessor's newest BSM that had arrived by t was (ms)."""
        pred = self._by_index.get(tr.index - 1)
        if pred is None or pred.bsm_t_s.size == 0:
            return None
        j = int(np.searchsorted(pred.bsm_t_s, t, side="right")) - 1
        return None if j < 0 else (t - float(pred.bsm_gen_s[j])) * 1000.0

    def close(self) -> None:
        pass
