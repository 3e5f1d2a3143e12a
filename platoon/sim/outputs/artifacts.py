"""Run folders: summary.json, the resolved config.toml, the time series and the figures."""

from __future__ import annotations

import gzip
import io
import os
import tempfile
from pathlib import Path

import numpy as np

from platoon.agent.spacing import time_gaps_s, time_headways_s
from platoon.config import to_toml
from platoon.errors import InputError
from platoon.sim.outputs.metrics import spacing_errors_m
from platoon.sim.outputs.records import Summary, summary_json
from platoon.sim.outputs.result import RunResult, Trace

TIMESERIES = "timeseries.csv.gz"
SUMMARY = "summary.json"  # written last, whole or not at all: the folder is complete
COLUMNS = [
    "t_s",
    "vehicle",
    "x_m",
    "v_mps",
    "a_mps2",
    "a_des_mps2",
    "throttle",
    "brake_mps2",
    "gap_m",
    "spacing_error_m",
    "time_gap_s",
    "time_headway_s",
    "mode",
]


def trace_series(trace: Trace, headway_s: float, standstill_m: float) -> dict[str, np.ndarray]:
    """The columns of COLUMNS as (steps, vehicles) arrays (``t_s``: (steps,))."""
    e = np.full_like(trace.gap_m, np.nan)
    e[:, 1:] = spacing_errors_m(trace, headway_s, standstill_m)
    tg = time_gaps_s(trace.gap_m, trace.v_mps)
    th = time_headways_s(trace.gap_m, trace.v_mps, standstill_m)
    return {
        "t_s": trace.t_s,
        "x_m": trace.x_m,
        "v_mps": trace.v_mps,
        "a_mps2": trace.a_mps2,
        "a_des_mps2": trace.a_des_mps2,
        "throttle": trace.throttle,
        "brake_mps2": trace.brake_mps2,
        "gap_m": trace.gap_m,
        "spacing_error_m": e,
        "time_gap_s": tg,
        "time_headway_s": th,
        "mode": trace.mode.astype(float),
    }


_FORMATS = ["%.3f", "%d"] + ["%.4f"] * (len(COLUMNS) - 3) + ["%d"]


def timeseries_csv(series: dict[str, np.ndarray], header: bool = True) -> bytes:
    """Rows of the time series as CSV text: one row per step and vehicle (long format, easy to
    load with pandas or numpy), after the column names if ``header``."""
    steps, n = series["x_m"].shape
    cols = [np.repeat(series["t_s"], n), np.tile(np.arange(n, dtype=float), steps)]
    cols += [series[c].reshape(-1) for c in COLUMNS[2:]]
    table = np.column_stack(cols)
    buf = io.BytesIO()
    if header:
        buf.write((",".join(COLUMNS) + "\n").encode())
    np.savetxt(buf, table, fmt=_FORMATS, delimiter=",")
    return buf.getvalue()


def write_timeseries(path: Path, series: dict[str, np.ndarray]) -> None:
    """A whole time series in one go (a run streams its own:
    ``platoon.sim.outputs.step_record``)."""
    with open(path, "wb") as fh:
        fh.write(gzip.compress(timeseries_csv(series), compresslevel=5))


def read_timeseries(path: Path) -> dict[str, np.ndarray]:
    """Columns of a run's time series as (steps, vehicles) arrays, plus ``t_s`` (steps,).
    (A run streams the file as one gzip member per chunk of its record; gzip reads the members
    as one.)"""
    try:
        with gzip.open(path, "rt", newline="") as fh:
            data = np.genfromtxt(fh, delimiter=",", names=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the time series ({exc})") from None
    n = int(np.max(data["vehicle"])) + 1
    out = {name: np.asarray(data[name]).reshape(-1, n) for name in COLUMNS if name != "vehicle"}
    out["t_s"] = out["t_s"][:, 0]
    return out


def prepare_run_folder(out: Path) -> None:
    """Make ``out`` and prove it can be written, before a run that would otherwise be lost at
    its end: an InputError naming the problem if not."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def write_run_folder(out: Path, result: RunResult, summary: Summary, figure: bool = True) -> None:
    """The end of a run folder: config.toml, the figures, then summary.json. A run recorded
    into the folder (``platoon.sim.outputs.step_record.RecordOptions.folder``) streamed
    timeseries.csv.gz and run.mcap into it as it went, and its figure draws the record's decimated
    copy (``RunResult.figure``); a run kept in memory (``RunResult.trace``: a sweep's) has its time
    series written here. ``figure``: draw platoon.png too (about 2 s; ``platoon-compare`` can
    draw it later from the time series)."""
    out.mkdir(parents=True, exist_ok=True)
    up = result.config.control.upper
    (out / "config.toml").write_bytes(to_toml(result.config))
    # The time series and figures go first: a summary.json says the folder is complete.
    series = result.figure
    if not (out / TIMESERIES).exists():
        if result.trace is None:
            raise ValueError("write_run_folder: the run kept neither a trace nor a run folder")
        series = trace_series(result.trace, up.headway_s, up.standstill_m)
        write_timeseries(out / TIMESERIES, series)
    if figure:
        from platoon.sim.outputs.plots import (  # matplotlib only for figures
            plot_birdseye,
            plot_runs,
        )

        if not series and result.trace is not None:
            series = trace_series(result.trace, up.headway_s, up.standstill_m)
        label = f"{summary.controller.upper()} h={up.headway_s:g} s"
        plot_runs(
            [(label, series, up.headway_s)],
            out / "platoon.png",
            title=f"{summary.scenario}, {summary.vehicles} vehicles",
        )
        if result.birdseye:  # a road with lanes: the bird's-eye figure (paper Figure 10)
            plot_birdseye(
                result.birdseye, out / "birdseye.png",
                title=f"{summary.scenario}: the road, the traffic and the targets chosen",
            )  # fmt: skip
    write_atomically(out / SUMMARY, (summary_json(summary, indent=2) + "\n").encode())


def write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all: a temporary file beside it, flushed to
    disk, then renamed over it (a run killed meanwhile leaves no half file; a sweep takes a
    run folder with a summary.json for a finished run)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
