"""The process backend's speed (prints JSON).

- lockstep: 8 agent processes on paper-idm, simulated seconds per wall second (goal >= 10x);
- lockstep CPU: CPU seconds (the world and every agent, all threads) per simulated second, from
  two runs of the command line that differ only in duration, so start-up cancels out. It says
  whether a run was slow for want of CPU or for waiting; it too moves with the machine (this VM
  loses time to steal and to its neighbours: 0.10-0.29 CPU-s per simulated second for the same
  code within one session), so compare changes by interleaved runs, old and new in turn;
- real time: N agents at 100 Hz for T s, the agents' deadline-miss ratio and loop jitter p99
  (goal for 8 agents: misses <= 0.1 %, jitter p99 <= 2 ms), for N = 8, 16, 32.

    python benchmarks/process_sim.py [--lockstep-s 75] [--repeat 5] [--realtime-s 30]
                                     [--sizes 8,16,32]

On this shared 2-core machine the lockstep rate varies by up to 2x between runs with the
machine's own speed (9 processes and their Zenoh threads compete for 2 cores, and the VM's
neighbours for the host): the lockstep case is repeated, the median reported with every run,
and ``calibration_ms`` (a fixed pure-Python loop, before each run and at the end) says how fast
the machine was meanwhile: 11-12 ms in its fast phases, up to 21 ms in its slow ones.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from platoon.sim.config import SimConfig
from platoon.sim.metrics import summarize
from platoon.sim.process import run_process


def lockstep(vehicles: int, seconds: float) -> dict[str, object]:
    cfg = msgspec.structs.replace(SimConfig(), vehicles=vehicles, duration_s=seconds)
    calibration = calibration_ms()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        r = run_process(cfg, workdir=Path(d))
    total = time.perf_counter() - t0
    s = summarize(r)
    return {
        "vehicles": vehicles,
        "sim_s": s["sim_s"],
        "loop_wall_s": r.wall_s,
        "realtime_factor": s["timing"]["realtime_factor"],
        "total_wall_s_with_startup": total,
        "ticks_per_s": (r.steps + 1) / r.wall_s,
        "collision": s["collision"],
        "calibration_ms_before": calibration,
    }


def calibration_ms() -> float:
    """The machine's speed right now: the median time of a fixed pure-Python loop (this VM's
    speed moves by up to 2x within an hour; read the rates against it)."""
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        acc = 0.0
        for i in range(300_000):
            acc += (i % 7) * 0.5
        times.append((time.perf_counter() - t0) * 1e3)
    return sorted(times)[2]


def _cli_cpu_s(vehicles: int, seconds: float) -> float:
    """CPU seconds of one ``platoon-sim --json`` run and all its agents."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    cli = Path(sys.executable).parent / "platoon-sim"
    subprocess.run(
        [str(cli), "--vehicles", str(vehicles), "--duration", str(seconds), "--json"],
        check=True,
        capture_output=True,
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def lockstep_cpu(vehicles: int, short_s: float, long_s: float) -> dict[str, object]:
    short = _cli_cpu_s(vehicles, short_s)
    long = _cli_cpu_s(vehicles, long_s)
    return {
        "vehicles": vehicles,
        "cpu_s_short_run": short,
        "cpu_s_long_run": long,
        "cpu_s_per_sim_s": (long - short) / (long_s - short_s),
    }


def realtime(vehicles: int, seconds: float) -> dict[str, object]:
    cfg = msgspec.structs.replace(SimConfig(), vehicles=vehicles, duration_s=seconds)
    with tempfile.TemporaryDirectory() as d:
        r = run_process(cfg, realtime=True, workdir=Path(d))
    s = summarize(r)
    return {
        "vehicles": vehicles,
        "sim_s": s["sim_s"],
        "realtime_factor": s["timing"]["realtime_factor"],
        "deadline_miss_ratio": s["timing"]["deadline_miss_ratio"],
        "loop_jitter_ms_p99": s["timing"]["loop_jitter_ms_p99"],
        "collision": s["collision"],
        "min_gap_m": s["min_gap_m"],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lockstep-s", type=float, default=75.0)
    ap.add_argument("--realtime-s", type=float, default=30.0)
    ap.add_argument("--sizes", default="8,16,32")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cpu-only", action="store_true", help="only the lockstep CPU cost")
    args = ap.parse_args()
    calibration_before = calibration_ms()
    cpu = [lockstep_cpu(8, 10.0, 40.0) for _ in range(args.repeat)]
    per_s = sorted(float(c["cpu_s_per_sim_s"]) for c in cpu)  # type: ignore[arg-type]
    if args.cpu_only:
        print(
            json.dumps(
                {
                    "lockstep_cpu_s_per_sim_s_median": per_s[len(per_s) // 2],
                    "cpu": cpu,
                    "calibration_ms": [calibration_before, calibration_ms()],
                }
            )
        )
        return
    runs = [lockstep(8, args.lockstep_s) for _ in range(args.repeat)]
    factors = sorted(float(r["realtime_factor"]) for r in runs)  # type: ignore[arg-type]
    out: dict[str, object] = {
        "benchmark": "process_sim",
        "lockstep_realtime_factor_median": factors[len(factors) // 2],
        "lockstep_cpu_s_per_sim_s_median": per_s[len(per_s) // 2],
        "cpu": cpu,
        "lockstep": runs,
        "calibration_ms_before_after_lockstep": [calibration_before, calibration_ms()],
        "realtime": [],
    }
    for n in (int(x) for x in args.sizes.split(",") if x):
        out["realtime"].append(realtime(n, args.realtime_s))  # type: ignore[attr-defined]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
