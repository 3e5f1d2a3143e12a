"""The world's per-step record, streamed to disk in fixed-size chunks as the run goes.

The world writes each step and vehicle into the chunk in progress (``Record``: flat lists, the
cheapest thing to write one value at a time); every ``CHUNK_S`` of simulated time the complete
chunk goes, as a :class:`~platoon.sim.outputs.result.Trace` of its rows, to a writer thread (the
world's loop never waits for the disk or the encoders unless it runs two chunks ahead), and from it
to:

- the summary's accumulators (``MotionStats``): always;
- with a run folder, ``timeseries.csv.gz`` (one gzip member per chunk, appended: the file
  reads whole up to its last chunk however the run ends), ``run.mcap``
  (``platoon.sim.outputs.run_mcap``) and a bounded copy of the plotted columns for the figure
  (``_Envelope``: each column's lowest and highest value per bucket of steps, as many
  buckets however long the run);
- with ``keep_trace``, binary chunk files in a temporary folder, read back as the run's whole
  ``Trace`` at the end and removed (tests, analysis, short runs).

So memory does not grow with the run's length: a chunk, its slack, and bounded copies.
"""

from __future__ import annotations

import gzip
import math
import queue
import shutil
import tempfile
import threading
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np

from platoon.agent.can_io import MODE_NAMES
from platoon.agent.spacing import TRACE_MIN_CLOSING_MPS, desired_gap_m, times_to_collision_s
from platoon.errors import InputError
from platoon.sim.outputs.artifacts import TIMESERIES, timeseries_csv, trace_series
from platoon.sim.outputs.energy import EnergyMeter
from platoon.sim.outputs.metrics import MotionStats
from platoon.sim.outputs.records import Event
from platoon.sim.outputs.result import Trace
from platoon.sim.outputs.run_mcap import (
    CHUNK_S,
    RECORDING,
    RecordingWriter,
    RunSettings,
    VehicleState,
)
from platoon.v2v.management import Pmm
from platoon.v2v.messages import ENVELOPE_DECODER
from platoon.v2v.security import Verifier

# Rows a round may sense ahead of the last complete one (the process backend senses a round of
# ticks, two at 50 Hz commands, before their reports arrive).
SLACK_ROWS = 64
# The figure's copy of the record (``_Envelope``): this many values per plotted column, two per
# bucket (its lowest and highest), however long the run: 2048 buckets of 8 vehicles, about
# two a pixel of the figure's 930-pixel axes (runs up to 20 s of 8 vehicles keep every step).
PLOT_SAMPLES = 32_768
PLOT_MIN_BUCKETS = 256  # (many vehicles: no fewer buckets than this)
PLOT_COLUMNS = ("v_mps", "a_mps2", "spacing_error_m", "time_headway_s")
# What a run folder takes on disk per vehicle and step (run.mcap about 72 B, timeseries.csv.gz
# about 20 B, measured on a 60 s paper-idm run of 8 vehicles), rounded up.
DISK_BYTES_PER_SAMPLE = 100
STATE_DECIMALS = 6  # the recording's state values, rounded (``Record._states``)
_FIELDS = ("x_m", "v_mps", "a_mps2", "a_des_mps2", "throttle", "brake_mps2", "gap_m")


@dataclass(frozen=True)
class RecordOptions:
    """Where a run's record goes. ``folder``: a run folder (run.mcap, timeseries.csv.gz and
    the figure's copy); ``keep_trace``: the whole ``Trace`` back at the end (``RunResult``)."""

    folder: Path | None = None
    keep_trace: bool = True


def check_disk(folder: Path, vehicle_steps: int) -> None:
    """A run folder that cannot hold the run's record is refused before the run (an
    InputError, one line) instead of failing when the disk fills."""
    need = vehicle_steps * DISK_BYTES_PER_SAMPLE
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if need > free:
        raise InputError(
            f"--out {folder}: the run's record ({vehicle_steps:,} vehicle-steps) needs about "
            f"{need / 1e9:.3g} GB of disk, more than the {free / 1e9:.3g} GB free there; "
            "run it shorter, with fewer vehicles, or without --out"
        )


class _TraceFiles:
    """Chunks as raw float64 (mode: int8) files in a temporary folder, one per column."""

    def __init__(self, n: int, lengths_m: tuple[float, ...]) -> None:
        self.n, self.lengths_m = n, lengths_m
        self.dir = Path(tempfile.mkdtemp(prefix="platoon-record-"))
        # Gone with this object (or at exit) whatever happens to the run: a world that is
        # never finished (a test's) leaves nothing behind.
        self._gone = weakref.finalize(self, shutil.rmtree, self.dir, ignore_errors=True)
        self.files: dict[str, IO[bytes]] = {
            name: open(self.dir / name, "wb")  # noqa: SIM115 - closed in close()
            for name in (*_FIELDS, "mode")
        }
        self.rows = 0

    def add(self, chunk: Trace) -> None:
        for name, fh in self.files.items():
            fh.write(np.ascontiguousarray(getattr(chunk, name)).tobytes())
        self.rows += chunk.t_s.size

    def close(self) -> None:
        for fh in self.files.values():
            fh.close()

    def load(self, dt: float) -> Trace:
        """The whole record, and the folder removed."""
        self.close()
        try:
            cols: dict[str, Any] = {
                name: np.fromfile(self.dir / name, dtype=float).reshape(-1, self.n)
                for name in _FIELDS
            }
            cols["mode"] = np.fromfile(self.dir / "mode", dtype=np.int8).reshape(-1, self.n)
        finally:
            self.remove()
        return Trace(t_s=np.arange(self.rows) * dt, lengths_m=self.lengths_m, **cols)

    def remove(self) -> None:
        self.close()
        self._gone()


class _Timeseries:
    """``timeseries.csv.gz`` as it streams: one gzip member per chunk (``gzip`` reads the
    members as one file)."""

    def __init__(self, path: Path) -> None:
        self.fh: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.header = True

    def add(self, series: dict[str, np.ndarray]) -> None:
        text = timeseries_csv(series, header=self.header)
        self.header = False
        self.fh.write(gzip.compress(text, compresslevel=5))
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


class _Envelope:
    """The figure's copy of the plotted columns: per column and vehicle, the lowest and the
    highest value of every ``stride`` consecutive steps (a bucket), and where in it they were.

    At most ``2 * buckets`` buckets are held; past that, neighbours merge pairwise and the
    stride doubles, so the copy never grows with the run's length. ``series`` gives the
    figure exactly ``buckets`` of them (regrouped: one or two held buckets each) as two rows,
    the bucket's extremes in the order they came: the line the figure draws covers every
    value the run had (a min/max decimation, the plotted picture of the whole record at the
    figure's resolution), and the figure draws as many points however long the run was
    (matplotlib's memory grows with its points: a copy that kept every k-th step drew
    between half and all of its cap, and drawing 25 000 rows of 8 vehicles peaked 20 MB
    above drawing 12 000; with 4096 rows a 60-minute run peaks within 1.3 % of a 10-minute
    one, ``benchmarks/record_memory.py``).

    Internally an empty bucket (every value NaN) has lo = +inf and hi = -inf."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.buckets = max(PLOT_MIN_BUCKETS, PLOT_SAMPLES // (2 * n))
        self.cap = 2 * self.buckets
        self.stride = 1
        self.width = np.zeros(0, dtype=np.int64)  # steps in each bucket (the last may be short)
        self.t0 = np.zeros(0)  # time of each bucket's first and last step
        self.t1 = np.zeros(0)
        # Per column: lo, hi (buckets x n) and the steps they were at.
        self.lo: dict[str, np.ndarray] = {c: np.zeros((0, n)) for c in PLOT_COLUMNS}
        self.hi: dict[str, np.ndarray] = {c: np.zeros((0, n)) for c in PLOT_COLUMNS}
        self.klo: dict[str, np.ndarray] = {c: np.zeros((0, n), np.int64) for c in PLOT_COLUMNS}
        self.khi: dict[str, np.ndarray] = {c: np.zeros((0, n), np.int64) for c in PLOT_COLUMNS}

    def add(self, series: dict[str, np.ndarray], k0: int) -> None:
        """Steps k0, k0 + 1, ... of the plotted columns (``trace_series``'s)."""
        t = np.asarray(series["t_s"], dtype=float)
        r = t.size
        if r == 0:
            return
        k = k0 + np.arange(r, dtype=np.int64)
        start = 0
        if self.width.size and self.width[-1] < self.stride:  # fill the short last bucket
            m = min(int(self.stride - self.width[-1]), r)
            self._append(series, k, t, 0, m, into_last=True)
            start = m
        if start < r:
            self._append(series, k, t, start, r, into_last=False)
        while self.width.size > self.cap:
            self._merge_pairs()

    def _append(
        self,
        series: dict[str, np.ndarray],
        k: np.ndarray,
        t: np.ndarray,
        a: int,
        b: int,
        into_last: bool,
    ) -> None:
        """Rows a..b-1 as new buckets of ``stride`` steps, or (``into_last``) into the last."""
        s = (b - a) if into_last else self.stride
        nb = -(-(b - a) // s)
        pad = nb * s - (b - a)
        width = np.full(nb, s, dtype=np.int64)
        width[-1] -= pad
        first = a + np.arange(nb) * s
        last = first + width - 1
        kk = np.concatenate([k[a:b], np.full(pad, k[b - 1])]).reshape(nb, s)
        for c in PLOT_COLUMNS:
            v = np.asarray(series[c][a:b], dtype=float)
            nan = np.isnan(v)
            low = np.where(nan, np.inf, v)
            high = np.where(nan, -np.inf, v)
            if pad:
                fill = np.full((pad, self.n), np.inf)
                low = np.concatenate([low, fill])
                high = np.concatenate([high, -fill])
            low = low.reshape(nb, s, self.n)
            high = high.reshape(nb, s, self.n)
            jlo, jhi = low.argmin(axis=1), high.argmax(axis=1)
            lo = np.take_along_axis(low, jlo[:, None, :], axis=1)[:, 0, :]
            hi = np.take_along_axis(high, jhi[:, None, :], axis=1)[:, 0, :]
            klo = np.take_along_axis(kk, jlo, axis=1)
            khi = np.take_along_axis(kk, jhi, axis=1)
            if into_last:
                j = slice(-1, None)
                lo, klo = _lower(self.lo[c][j], self.klo[c][j], lo, klo)
                hi, khi = _higher(self.hi[c][j], self.khi[c][j], hi, khi)
                self.lo[c][j], self.klo[c][j], self.hi[c][j], self.khi[c][j] = lo, klo, hi, khi
            else:
                self.lo[c] = np.concatenate([self.lo[c], lo])
                self.hi[c] = np.concatenate([self.hi[c], hi])
                self.klo[c] = np.concatenate([self.klo[c], klo])
                self.khi[c] = np.concatenate([self.khi[c], khi])
        if into_last:
            self.width[-1] += b - a
            self.t1[-1] = t[b - 1]
        else:
            self.width = np.concatenate([self.width, width])
            self.t0 = np.concatenate([self.t0, t[first]])
            self.t1 = np.concatenate([self.t1, t[last]])

    def _merge_pairs(self) -> None:
        """Buckets 2j and 2j + 1 become one (an odd last one stays alone, short)."""
        nb = self.width.size
        a = np.arange(0, nb, 2)
        self._set(self._grouped(a, np.minimum(a + 1, nb - 1)))
        self.stride *= 2

    def _grouped(self, a: np.ndarray, b: np.ndarray) -> _Buckets:
        """Buckets a[g] and b[g] (the same, or the next) as one, bucket g."""
        two = b != a
        lo, hi, klo, khi = {}, {}, {}, {}
        for c in PLOT_COLUMNS:
            lo[c], klo[c] = _lower(self.lo[c][a], self.klo[c][a], self.lo[c][b], self.klo[c][b])
            hi[c], khi[c] = _higher(self.hi[c][a], self.khi[c][a], self.hi[c][b], self.khi[c][b])
        width = self.width[a] + np.where(two, self.width[b], 0)
        return _Buckets(width, self.t0[a], self.t1[b], lo, hi, klo, khi)

    def _held(self) -> _Buckets:
        return _Buckets(self.width, self.t0, self.t1, self.lo, self.hi, self.klo, self.khi)

    def _set(self, g: _Buckets) -> None:
        self.width, self.t0, self.t1 = g.width, g.t0, g.t1
        self.lo, self.hi, self.klo, self.khi = g.lo, g.hi, g.klo, g.khi

    def series(self) -> dict[str, np.ndarray]:
        """The figure's rows (``t_s`` and the plotted columns, NaN where a bucket had no
        value): one per step while every bucket is one step, else two per bucket."""
        nb = self.width.size
        if nb == 0:
            return {}
        g = self._held()
        if nb > self.buckets:  # exactly ``buckets`` for the figure, one or two held each
            starts = (np.arange(self.buckets) * nb) // self.buckets
            g = self._grouped(starts, np.append(starts[1:], nb) - 1)
        out: dict[str, np.ndarray] = {}
        if not np.any(g.width > 1):
            out["t_s"] = g.t0.copy()
            for c in PLOT_COLUMNS:
                out[c] = np.where(np.isinf(g.lo[c]), np.nan, g.lo[c])
            return out
        out["t_s"] = np.column_stack([g.t0, g.t1]).ravel()
        for c in PLOT_COLUMNS:
            lo, hi = g.lo[c], g.hi[c]
            lo_first = g.klo[c] <= g.khi[c]
            first, second = np.where(lo_first, lo, hi), np.where(lo_first, hi, lo)
            rows = np.stack([first, second], axis=1).reshape(2 * first.shape[0], self.n)
            out[c] = np.where(np.isinf(rows), np.nan, rows)
        return out


@dataclass(frozen=True, slots=True)
class _Buckets:
    """``_Envelope``'s buckets: steps in each, times of their first and last step, and per
    column the lowest and highest values with their steps."""

    width: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    lo: dict[str, np.ndarray]
    hi: dict[str, np.ndarray]
    klo: dict[str, np.ndarray]
    khi: dict[str, np.ndarray]


def _lower(
    va: np.ndarray, ka: np.ndarray, vb: np.ndarray, kb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The lower of two (value, step) arrays, elementwise; ties keep the earlier step."""
    take_b = (vb < va) | ((vb == va) & (kb < ka))
    return np.where(take_b, vb, va), np.where(take_b, kb, ka)


def _higher(
    va: np.ndarray, ka: np.ndarray, vb: np.ndarray, kb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The higher of two (value, step) arrays, elementwise; ties keep the earlier step."""
    take_b = (vb > va) | ((vb == va) & (kb < ka))
    return np.where(take_b, vb, va), np.where(take_b, kb, ka)


class Record:
    """The chunk in progress and where complete chunks go. The world writes step k, vehicle i
    at ``(k - base) * n + i`` of the lists; ``commit(k)``: every step before k is complete."""

    def __init__(
        self,
        n: int,
        dt: float,
        lengths_m: Sequence[float],
        headway_s: float,
        standstill_m: float,
        options: RecordOptions,
        settings: RunSettings,
    ) -> None:
        self.n, self.dt, self.lengths_m = n, dt, tuple(lengths_m)
        self.headway_s, self.standstill_m = headway_s, standstill_m
        self.chunk_rows = max(1, round(CHUNK_S / dt))
        self._t_ns = round(dt * 1e9)
        cap = (self.chunk_rows + SLACK_ROWS) * n
        self.X = [0.0] * cap
        self.V = [0.0] * cap
        self.A = [0.0] * cap
        self.AD = [0.0] * cap
        self.TH = [0.0] * cap
        self.BR = [0.0] * cap
        self.G = [math.nan] * cap
        self.M = [0] * cap
        # The energy's inputs (``energy``): each vehicle's road grade (rad) and drag ratio.
        self.GR = [0.0] * cap
        self.DR = [1.0] * cap
        self.energy: EnergyMeter | None = None
        self.base = 0  # the step of the lists' first row
        self.stats = MotionStats(n, headway_s, standstill_m, dt)
        self._trace = _TraceFiles(n, self.lengths_m) if options.keep_trace else None
        folder = options.folder
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        self._series = _Timeseries(folder / TIMESERIES) if folder else None
        self._mcap = RecordingWriter(folder / RECORDING, settings) if folder else None
        self._plot = _Envelope(n) if folder else None
        self.verifier: Verifier | None = None
        self.finished = False
        # What the recording gets with the next chunk: events and BSMs heard meanwhile.
        self._events: list[Event] = []
        self._bsms: list[tuple[int, bytes, float, float]] = []
        self._pmms: list[tuple[int, float, list[Pmm]]] = []
        self._writer = _Writer(self._write)

    @property
    def records_mcap(self) -> bool:
        return self._mcap is not None

    @property
    def records_bsms(self) -> bool:
        """Whether BSMs are recorded (a recording, and a verifier to hear them with)."""
        return self._mcap is not None and self.verifier is not None

    # -- the world's side: chunks handed to the writer --------------------------------------
    def commit(self, k: int) -> None:
        """Every step before k is complete: hand over the chunks that are."""
        while k - self.base >= self.chunk_rows:
            self._emit(self.chunk_rows)

    def _chunk(self, rows: int) -> Trace:
        used, n = rows * self.n, self.n

        def arr(lst: list[float]) -> np.ndarray:
            return np.asarray(lst[:used], dtype=float).reshape(rows, n)

        return Trace(
            t_s=(self.base + np.arange(rows)) * self.dt,
            x_m=arr(self.X),
            v_mps=arr(self.V),
            a_mps2=arr(self.A),
            a_des_mps2=arr(self.AD),
            throttle=arr(self.TH),
            brake_mps2=arr(self.BR),
            gap_m=arr(self.G),
            mode=np.asarray(self.M[:used], dtype=np.int8).reshape(rows, n),
            lengths_m=self.lengths_m,
        )

    def _emit(self, rows: int) -> None:
        """The first ``rows`` steps of the lists, as a chunk, to the writer; the rows after
        them (sensed ahead, or not yet) move to the front."""
        used, n = rows * self.n, self.n
        item = _Item(
            self._chunk(rows), self.base, self._events, self._bsms, self._pmms,
            np.asarray(self.GR[:used], dtype=float).reshape(rows, n),
            np.asarray(self.DR[:used], dtype=float).reshape(rows, n),
        )  # fmt: skip
        self._events, self._bsms, self._pmms = [], [], []
        for lst, fill in (
            (self.X, 0.0), (self.V, 0.0), (self.A, 0.0), (self.AD, 0.0), (self.TH, 0.0),
            (self.BR, 0.0), (self.G, math.nan),
        ):  # fmt: skip
            _shift(lst, used, fill)
        _shift(self.M, used, 0)
        _shift(self.GR, used, 0.0)
        _shift(self.DR, used, 1.0)
        self.base += rows
        self._writer.put(item)

    def event(self, event: Event) -> None:
        if self._mcap is not None:
            self._events.append(event)

    def bsm(self, sender: int, raw: bytes, now_s: float, epoch_s: float = 0.0) -> None:
        """A BSM on the air from ``sender``'s key: recorded if the platoon's verifier takes it
        at ``now_s`` (as any listener would), as the verified message (checked on the
        writer's thread). ``epoch_s``: the time of the BSMs' clock at simulated time 0 (real
        time: agents stamp with the wall clock; lockstep: 0)."""
        if self._mcap is not None and self.verifier is not None:
            self._bsms.append((sender, raw, now_s, epoch_s))

    def pmm(self, sender: int, t_s: float, messages: list[Pmm]) -> None:
        """A bundle of management messages ``sender`` signed at simulated ``t_s``, verified
        by the world's observer: recorded (``platoon.Pmm``)."""
        if self._mcap is not None:
            self._pmms.append((sender, t_s, messages))

    def finish(self, k_done: int) -> None:
        """The run ended at step ``k_done``: its last chunk written, and the files closed.
        Raises what the writer could not write."""
        if self.finished:
            return
        try:
            rows = max(0, k_done - self.base + 1)
            if rows or self._events or self._bsms or self._pmms:
                self._emit(rows)
        finally:
            self.close()
        self._writer.raise_error()

    def close(self) -> None:
        """Stop the writer after what it has, and close every file (a run that failed: what
        was written stays readable)."""
        if self.finished:
            return
        self.finished = True
        try:
            self._writer.stop()
        finally:
            if self._series is not None:
                self._series.close()
            if self._mcap is not None:
                self._mcap.close()
            if self._trace is not None:
                self._trace.close()

    def trace(self) -> Trace | None:
        """The whole record (``keep_trace``), read back from its chunk files, which go."""
        if self._trace is None:
            return None
        trace = self._trace.load(self.dt)
        self._trace = None
        return trace

    def discard(self) -> None:
        """Remove the temporary chunk files (nobody will read the trace)."""
        if self._trace is not None:
            self._trace.remove()
            self._trace = None

    def plot_series(self) -> dict[str, np.ndarray]:
        """The figure's rows (``_Envelope.series``; empty without a run folder), after
        ``finish``."""
        return self._plot.series() if self._plot is not None else {}

    # -- the writer's side -------------------------------------------------------------------
    def _write(self, item: _Item) -> None:
        chunk, k0 = item.chunk, item.k0
        self.stats.add(chunk)
        if self.energy is not None:
            self.energy.add_chunk(chunk.v_mps, chunk.a_mps2, item.grade_rad, item.drag_ratio)
        if self._trace is not None:
            self._trace.add(chunk)
        if self._mcap is not None:
            for ev in item.events:
                self._mcap.event(round(ev.t_s * 1e9), ev)
            for sender, raw, now_s, epoch_s in item.bsms:
                self._write_bsm(sender, raw, now_s, epoch_s)
            for sender, t_s, msgs in item.pmms:
                fields = {"t_s": t_s, "vehicle": sender, "messages": [_named(m) for m in msgs]}
                self._mcap.pmm(sender, round(t_s * 1e9), fields)
        if self._series is not None or self._mcap is not None or self._plot is not None:
            series = trace_series(chunk, self.headway_s, self.standstill_m)
            if self._series is not None:
                self._series.add(series)
            if self._plot is not None:
                self._plot.add(series, k0)
            if self._mcap is not None:
                self._states(chunk, k0, series)
                self._mcap.flush()

    def _write_bsm(self, sender: int, raw: bytes, now_s: float, epoch_s: float) -> None:
        assert self._mcap is not None and self.verifier is not None
        bsm = self.verifier.accept(raw, round(now_s * 1e6))
        if bsm is None or bsm.vehicle_id != sender:
            return
        fields = msgspec.structs.asdict(bsm)
        for drop in ("version", "vehicle_id", "generation_time_us"):
            del fields[drop]
        t_ns = max(0, bsm.generation_time_us * 1000 - round(epoch_s * 1e9))
        fields["t_s"] = t_ns / 1e9
        fields["vehicle"] = sender
        fields["bytes"] = len(raw)
        fields["certificate"] = ENVELOPE_DECODER.decode(raw).certificate is not None
        self._mcap.bsm(sender, t_ns, fields)

    def _states(self, chunk: Trace, k0: int, series: dict[str, np.ndarray]) -> None:
        assert self._mcap is not None
        n = self.n
        v, gap = chunk.v_mps, chunk.gap_m
        desired = desired_gap_m(v, self.headway_s, self.standstill_m)
        desired[:, 0] = np.nan
        ttc = np.full_like(gap, np.nan)
        ttc[:, 1:] = times_to_collision_s(gap[:, 1:], v[:, 1:], v[:, :-1], TRACE_MIN_CLOSING_MPS)
        # Rounded to 1e-6 of their units (a micrometre, a microsecond): far below any sensor's
        # resolution, and the file is less than half the size of full 17-digit floats.
        cols = [
            np.round(c, STATE_DECIMALS).tolist()
            for c in (
                chunk.x_m, v, chunk.a_mps2, chunk.a_des_mps2, gap, desired,
                series["spacing_error_m"], series["time_headway_s"], ttc, chunk.throttle,
                chunk.brake_mps2,
            )
        ]  # fmt: skip
        modes = chunk.mode.tolist()
        names = MODE_NAMES
        t_ns = [(k0 + r) * self._t_ns for r in range(chunk.t_s.size)]
        rows = []
        for r, t in enumerate(t_ns):
            x, sp, a, ad, g, dg, e, th, tc, thr, br = (c[r] for c in cols)
            m = modes[r]
            t_s = t / 1e9
            rows.append(
                [
                    VehicleState(
                        t_s,
                        i,
                        i,
                        names.get(m[i], "safe-stop"),
                        x[i],
                        sp[i],
                        a[i],
                        ad[i],
                        g[i],
                        dg[i],
                        e[i],
                        th[i],
                        tc[i],
                        thr[i],
                        br[i],
                    )
                    for i in range(n)
                ]
            )
        self._mcap.states(t_ns, rows)


def _named(msg: msgspec.Struct) -> dict[str, Any]:
    """A management message as the recording has it: its fields by name (nested ones too,
    where the wire has arrays), and its ``type``."""
    out: dict[str, Any] = {"type": type(msg).__name__}
    for name in msg.__struct_fields__:
        v = getattr(msg, name)
        out[name] = _named(v) if isinstance(v, msgspec.Struct) else v
    return out


@dataclass(frozen=True, slots=True)
class _Item:
    """A complete chunk of the record (its first step ``k0``), with the events and BSMs that
    came while it was written."""

    chunk: Trace
    k0: int
    events: list[Event]
    bsms: list[tuple[int, bytes, float, float]]
    pmms: list[tuple[int, float, list[Pmm]]]
    grade_rad: np.ndarray  # (steps, vehicles)
    drag_ratio: np.ndarray


class _Writer:
    """The thread that writes the record's chunks, in order, off the world's loop (which
    then never stalls for a chunk: a real-time world keeps its ticks). At most ``QUEUED``
    chunks wait for it; the world waits when it runs that far ahead, so memory stays bounded.
    What it fails to write is kept, and raised by ``raise_error`` (``Record.finish``)."""

    QUEUED = 2

    def __init__(self, write: Callable[[_Item], None]) -> None:
        self._write = write
        self._queue: queue.Queue[_Item | None] = queue.Queue(maxsize=self.QUEUED)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="record-writer", daemon=True)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue  # (drained: the world must not block on a writer that failed)
            try:
                self._write(item)
            except BaseException as exc:  # kept for the world's thread
                self._error = exc

    def put(self, item: _Item) -> None:
        if self._thread.ident is None:  # (started with the first chunk)
            self._thread.start()
        self._queue.put(item)

    def stop(self) -> None:
        """After what is queued is written."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()

    def raise_error(self) -> None:
        if self._error is not None:
            raise self._error


def _shift(lst: list[Any], used: int, fill: object) -> None:
    """Move what follows the first ``used`` values to the front, fill the rest."""
    rest = len(lst) - used
    lst[:rest] = lst[used:]
    lst[rest:] = [fill] * used
