"""Peak memory of the world against the run's length: lockstep runs of 8 vehicles (in-process:
the world and the agents in one process), 10 and 60 simulated minutes, each in a fresh
subprocess that reports its peak resident set (VmHWM from /proc/self/status), at the end and
after the run before its figure is drawn (``peak_rss_run_mb``).

The record streams to disk in chunks (``platoon.sim.outputs.step_record``), so the peak should not
grow with the duration: the goal is the 60-minute run within 10 % of the 10-minute one. Two ways a
run is recorded: ``summary`` (``platoon-sim`` without ``--out``: the summary's accumulators only)
and ``out`` (with a run folder: run.mcap, timeseries.csv.gz and the figure's copy).

Measured on this VM (2 cores shared with other sessions, load 5-15), twice each, at 70ea3d0
and after the figure's copy became a fixed-size envelope
(``platoon.sim.outputs.step_record._Envelope``):

    out, 10 / 60 min peak     70ea3d0: 134.9 / 147.1 (1.090), 135.6 / 148.9 (1.098) MB
                              after:   122.4 / 122.5 (1.001), 122.6 / 124.3 (1.013) MB
    out, the run alone        70ea3d0: - , 104.3 / 108.6 (1.041); after: 1.016, 1.016
    summary, 10 / 60 min      70ea3d0: 1.058, 1.059; after: 1.048, 1.054

What grew was the figure: its copy kept every k-th step, k doubling, so it drew between
half and all of its cap (15 000 rows at 10 min, 22 500 at 60) and matplotlib's peak grows
with its points. ``MALLOC_ARENA_MAX=1`` (one malloc arena, the writer thread's included)
took 3-5 MB off the run's peak before (the copy's concatenations on the writer thread) and
nothing after. Of the summary's remaining 4 MB, the V2V latencies then kept per delivered BSM
(8 B each) were about 2 MB an hour (since a bounded histogram, ``platoon.histogram``); the rest
was not found.

``--code DIR`` runs another checkout's code the same way (e.g. a worktree of main before the
streaming record, whose world kept every sample in memory), for contrast.

``--overhead PAIRS`` measures instead what recording into a run folder costs in time:
interleaved pairs of 1-minute runs, ``summary`` then ``out``, each in its own subprocess; the
ratio of their wall times, median and spread.

    python benchmarks/record_memory.py [--minutes 10 60] [--modes summary out] [--code DIR]
    python benchmarks/record_memory.py --overhead 5

prints one JSON object.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
GOAL_RATIO = 1.10


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def one_run(minutes: float, mode: str) -> dict[str, Any]:
    """In this process: one run, and what it cost."""
    import msgspec

    from platoon.sim.backends.inproc import run_inproc
    from platoon.sim.config import SimConfig
    from platoon.sim.outputs.metrics import summarize

    cfg = msgspec.structs.replace(
        SimConfig(), vehicles=8, backend="inproc", duration_s=minutes * 60.0, scenario="urban"
    )
    streaming = "record" in inspect.signature(run_inproc).parameters
    rss_before_kb = _status_kb("VmRSS")
    with tempfile.TemporaryDirectory() as d:
        kw: dict[str, Any] = {}
        if streaming:
            from platoon.sim.outputs.step_record import RecordOptions

            folder = Path(d) if mode == "out" else None
            kw["record"] = RecordOptions(folder=folder, keep_trace=False)
        t0 = time.perf_counter()
        result = run_inproc(cfg, **kw)
        peak_run_kb = _status_kb("VmHWM")  # the run's, before the figure is drawn
        summary = summarize(result)
        if streaming and mode == "out":  # as platoon-sim --out ends: the figure, the summary
            from platoon.sim.outputs.artifacts import write_run_folder

            write_run_folder(Path(d), result, summary)
        wall = time.perf_counter() - t0
        files = {p.name: p.stat().st_size for p in Path(d).iterdir()}
    return {
        "minutes": minutes,
        "mode": mode if streaming else "whole-trace",
        "streaming_record": streaming,
        "sim_s": summary.sim_s,
        "wall_s": wall,
        "rss_before_run_mb": rss_before_kb / 1024,
        "peak_rss_mb": _status_kb("VmHWM") / 1024,
        "peak_rss_run_mb": peak_run_kb / 1024,
        "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "files_bytes": files,
        "bytes_per_vehicle_step": (
            sum(files.values()) / ((summary.sim_s / 0.01 + 1) * 8) if files else None
        ),
    }


def in_subprocess(minutes: float, mode: str, code: Path) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(code)}
    p = subprocess.run(
        [sys.executable, str(HERE), "--one", str(minutes), "--mode", mode],
        capture_output=True, text=True, env=env, check=False, cwd=code,
    )  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(f"run of {minutes} min ({mode}, {code}) failed: {p.stderr[-2000:]}")
    out: dict[str, Any] = json.loads(p.stdout)
    out["code"] = str(code)
    return out


def overhead(pairs: int, code: Path) -> dict[str, Any]:
    walls: dict[str, list[float]] = {"summary": [], "out": []}
    for _ in range(pairs):
        for mode in walls:
            walls[mode].append(in_subprocess(1.0, mode, code)["wall_s"])
    ratios = sorted(o / s for s, o in zip(walls["summary"], walls["out"], strict=True))
    return {
        "what": "wall time of a 1-minute 8-vehicle in-process run with a run folder over the "
        "same run without (each pair back to back)",
        "pairs": pairs,
        "ratio_median": statistics.median(ratios),
        "ratio_min": ratios[0],
        "ratio_max": ratios[-1],
        "wall_s_summary_median": statistics.median(walls["summary"]),
        "wall_s_out_median": statistics.median(walls["out"]),
        "cpu_count": os.cpu_count(),
        "loadavg_1min": os.getloadavg()[0],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0])
    ap.add_argument("--modes", nargs="+", default=["summary", "out"], choices=["summary", "out"])
    ap.add_argument("--code", type=Path, default=HERE.parents[1], help="checkout to run")
    ap.add_argument("--overhead", type=int, metavar="PAIRS", help="time cost of a run folder")
    ap.add_argument("--one", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="summary", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one_run(args.one, args.mode)))
        return 0
    if args.overhead:
        print(json.dumps(overhead(args.overhead, args.code), indent=2))
        return 0
    runs = [in_subprocess(m, mode, args.code) for mode in args.modes for m in args.minutes]
    report: dict[str, Any] = {"vehicles": 8, "scenario": "urban", "runs": runs, "ratios": {}}
    lo, hi = min(args.minutes), max(args.minutes)
    for mode in {r["mode"] for r in runs}:
        peak = {r["minutes"]: r["peak_rss_mb"] for r in runs if r["mode"] == mode}
        run_peak = {r["minutes"]: r.get("peak_rss_run_mb") for r in runs if r["mode"] == mode}
        if lo in peak and hi in peak and lo != hi:
            ratio = peak[hi] / peak[lo]
            report["ratios"][mode] = {
                f"peak_{hi:g}min_over_{lo:g}min": ratio,
                "goal": GOAL_RATIO,
                "met": ratio <= GOAL_RATIO,
            }
            if run_peak[lo] and run_peak[hi]:  # (the run alone, before the figure)
                report["ratios"][mode]["run_only"] = run_peak[hi] / run_peak[lo]
    report["loadavg_1min"] = os.getloadavg()[0]
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
