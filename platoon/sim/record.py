"""The world's per-step record, streamed to disk in fixed-size chunks as the run goes.

The world writes each step and vehicle into the chunk in progress (``Record``: flat lists, the
cheapest thing to write one value at a time); every ``CHUNK_S`` of simulated time the complete
chunk goes, as a :class:`~platoon.sim.trace.Trace` of its rows, to a writer thread (the world's
loop never waits for the disk or the encoders unless it runs two chunks ahead), and from it to:

- the summary's accumulators (``MotionStats``): always;
- with a run folder, ``timeseries.csv.gz`` (one gzip member per chunk, appended: the file
  reads whole up to its last chunk however the run ends), ``run.mcap``
  (``platoon.sim.recording``) and a decimated copy of the plotted columns for the figure (at
  most ``PLOT_SAMPLES`` values, every k-th step);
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np

from platoon.agent.can_io import MODE_NAMES
from platoon.errors import InputError
from platoon.sim.artifacts import TIMESERIES, timeseries_csv, trace_series
from platoon.sim.metrics import MotionStats
from platoon.sim.recording import (
    CHUNK_S,
    RECORDING,
    RecordingWriter,
    RunSettings,
    VehicleState,
)
from platoon.sim.trace import Trace
from platoon.v2v.messages import ENVELOPE_DECODER
from platoon.v2v.security import Verifier

# Rows a round may sense ahead of the last complete one (the process backend senses a round of
# ticks, two at 50 Hz commands, before their reports arrive).
SLACK_ROWS = 64
# The figure's copy of the record: at most this many values per plotted column; past it every
# second kept step is dropped (runs up to ~200 s of 8 vehicles keep every step).
PLOT_SAMPLES = 200_000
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

    def __init__(self, n: int, length_m: float) -> None:
        self.n, self.length_m = n, length_m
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
        return Trace(t_s=np.arange(self.rows) * dt, length_m=self.length_m, **cols)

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


class _Decimated:
    """The figure's copy of the plotted columns: every ``stride``-th step, at most
    ``PLOT_SAMPLES`` values a column (the stride doubles when it would be more)."""

    def __init__(self, n: int) -> None:
        self.cap_rows = max(1000, PLOT_SAMPLES // n)
        self.stride = 1
        self.parts: list[dict[str, np.ndarray]] = []
        self.rows = 0

    def add(self, series: dict[str, np.ndarray], k0: int) -> None:
        k = k0 + np.arange(series["t_s"].size)
        keep = k % self.stride == 0
        part = {c: series[c][keep] for c in ("t_s", *PLOT_COLUMNS)}
        part["k"] = k[keep]
        self.parts.append(part)
        self.rows += int(np.count_nonzero(keep))
        while self.rows > self.cap_rows:
            whole = self._joined()
            self.stride *= 2
            keep = whole["k"] % self.stride == 0
            self.parts = [{c: v[keep] for c, v in whole.items()}]
            self.rows = int(np.count_nonzero(keep))

    def _joined(self) -> dict[str, np.ndarray]:
        return {c: np.concatenate([p[c] for p in self.parts]) for c in self.parts[0]}

    def series(self) -> dict[str, np.ndarray]:
        return self._joined() if self.parts else {}


class Record:
    """The chunk in progress and where complete chunks go. The world writes step k, vehicle i
    at ``(k - base) * n + i`` of the lists; ``commit(k)``: every step before k is complete."""

    def __init__(
        self,
        n: int,
        dt: float,
        length_m: float,
        headway_s: float,
        standstill_m: float,
        options: RecordOptions,
        settings: RunSettings,
    ) -> None:
        self.n, self.dt, self.length_m = n, dt, length_m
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
        self.base = 0  # the step of the lists' first row
        self.stats = MotionStats(n, headway_s, standstill_m, dt)
        self._trace = _TraceFiles(n, length_m) if options.keep_trace else None
        folder = options.folder
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        self._series = _Timeseries(folder / TIMESERIES) if folder else None
        self._mcap = RecordingWriter(folder / RECORDING, settings) if folder else None
        self._plot = _Decimated(n) if folder else None
        self.verifier: Verifier | None = None
        self.finished = False
        # What the recording gets with the next chunk: events and BSMs heard meanwhile.
        self._events: list[dict[str, object]] = []
        self._bsms: list[tuple[int, bytes, float, float]] = []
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
            length_m=self.length_m,
        )

    def _emit(self, rows: int) -> None:
        """The first ``rows`` steps of the lists, as a chunk, to the writer; the rows after
        them (sensed ahead, or not yet) move to the front."""
        item = _Item(self._chunk(rows), self.base, self._events, self._bsms)
        self._events, self._bsms = [], []
        used = rows * self.n
        for lst, fill in (
            (self.X, 0.0), (self.V, 0.0), (self.A, 0.0), (self.AD, 0.0), (self.TH, 0.0),
            (self.BR, 0.0), (self.G, math.nan),
        ):  # fmt: skip
            _shift(lst, used, fill)
        _shift(self.M, used, 0)
        self.base += rows
        self._writer.put(item)

    def event(self, event: dict[str, object]) -> None:
        if self._mcap is not None:
            self._events.append(event)

    def bsm(self, sender: int, raw: bytes, now_s: float, epoch_s: float = 0.0) -> None:
        """A BSM on the air from ``sender``'s key: recorded if the platoon's verifier takes it
        at ``now_s`` (as any listener would), as the verified message (checked on the
        writer's thread). ``epoch_s``: the time of the BSMs' clock at simulated time 0 (real
        time: agents stamp with the wall clock; lockstep: 0)."""
        if self._mcap is not None and self.verifier is not None:
            self._bsms.append((sender, raw, now_s, epoch_s))

    def finish(self, k_done: int) -> None:
        """The run ended at step ``k_done``: its last chunk written, and the files closed.
        Raises what the writer could not write."""
        if self.finished:
            return
        try:
            rows = max(0, k_done - self.base + 1)
            if rows or self._events or self._bsms:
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
        """The figure's decimated copy (empty without a run folder), after ``finish``."""
        return self._plot.series() if self._plot is not None else {}

    # -- the writer's side -------------------------------------------------------------------
    def _write(self, item: _Item) -> None:
        chunk, k0 = item.chunk, item.k0
        self.stats.add(chunk)
        if self._trace is not None:
            self._trace.add(chunk)
        if self._mcap is not None:
            for ev in item.events:
                t = ev["t_s"]
                self._mcap.event(round(float(t) * 1e9) if isinstance(t, int | float) else 0, ev)
            for sender, raw, now_s, epoch_s in item.bsms:
                self._write_bsm(sender, raw, now_s, epoch_s)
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
        desired = self.standstill_m + self.headway_s * v
        desired[:, 0] = np.nan
        ttc = np.full_like(gap, np.nan)
        closing = v[:, 1:] - v[:, :-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc[:, 1:] = np.where(closing > 1e-6, gap[:, 1:] / closing, np.nan)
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


@dataclass(frozen=True, slots=True)
class _Item:
    """A complete chunk of the record (its first step ``k0``), with the events and BSMs that
    came while it was written."""

    chunk: Trace
    k0: int
    events: list[dict[str, object]]
    bsms: list[tuple[int, bytes, float, float]]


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
