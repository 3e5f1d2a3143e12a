"""The process backend's speed (prints JSON).

- lockstep: 8 agent processes on paper-idm, simulated seconds per wall second (goal >= 10x);
- lockstep against its floor: the same run with floor agents (``floor_agent.py``: the same
  processes, Zenoh sessions, CAN frames, BSMs signed, verified and awaited, but no perception,
  estimation or control: they replay what the real agents sent), right after each real run:
  ``ratio`` = realtime_factor / floor_realtime_factor per pair, its median and spread over the
  pairs (goal: >= 0.75, and >= 10x real time whenever the floor is above 15x). The machine's
  speed moves several-fold from hour to hour; the ratio of two runs a minute apart moves less.
  Each pair also says whether the floor completed the same ticks (``k_done``) with the same
  trace as the real run, and what the agents cost in CPU (``agents_cpu_ratio``: real over
  floor, start-up included, steadier than any wall-clock figure);
- lockstep CPU: CPU seconds (the world and every agent, all threads) per simulated second, from
  two runs of the command line that differ only in duration, so start-up cancels out. It says
  whether a run was slow for want of CPU or for waiting; it too moves with the machine (this VM
  loses time to steal and to its neighbours: 0.10-0.29 CPU-s per simulated second for the same
  code within one session), so compare changes by interleaved runs, old and new in turn;
- real time: N agents at 100 Hz for T s, the agents' deadline-miss ratio and loop jitter p99
  (goal for 8 agents: misses <= 0.1 %, jitter p99 <= 2 ms), for N = 8, 16, 32.

    python benchmarks/process_sim.py [--lockstep-s 75] [--repeat 5] [--realtime-s 30]
                                     [--sizes 8,16,32] [--floor-only | --cpu-only]

On this shared 2-core machine the lockstep rate varies by up to 2x between runs with the
machine's own speed (9 processes and their Zenoh threads compete for 2 cores, and the VM's
neighbours for the host): the lockstep case is repeated, the median reported with every run,
and ``calibration_ms`` (a fixed pure-Python loop, before each run and at the end) says how fast
the machine was meanwhile: 11-12 ms in its fast phases, up to 21 ms in its slow ones, 40-95 ms
while other jobs load it.

Measured so (four invocations, five 30 s pairs each, calibration 38-131 ms, load average 4-9):
the ratio's median 0.96, 0.74, 0.84 and 0.97 (all 20 pairs: median 0.87, 0.61-1.36), the
floor at 3.8-6.2x real time; the real agents' CPU 1.07x the floor's (median of 15 pairs).
Per agent cycle (thread CPU) the real agent spent 145 us and the floor 108 us, the difference
all in ``AgentCore.step`` (50 us against the floor's 16 us); the rest of a cycle, and the Zenoh
threads, are the protocol both run.

2026-12-17, five 30 s pairs each (calibration 21-41 ms, load average 1-3), with four modules
compiled (``platoon/native.py``): 8 agents, ratio 0.81 (0.65-1.03), real 4.0-5.2x real time,
floor 5.1-6.7x, agents' CPU 1.10x the floor's; the same code uncompiled an hour earlier, beside
a helper's runs: 0.80 (0.63-0.98), floor 3.3-5.7x. The floor is never above 15x with 8 agents
here, so ``--floor-vehicles 2``: floor 18.2-25.1x (above 15x in every pair), real 14.5-20.4x
(at least 10x in every pair), ratio 0.81 (0.80-0.93); uncompiled 0.90 (0.76-0.96), real
18.6-22.9x, floor 20.7-25.6x. The ratio's spread is wider than its margin over 0.75 with 8
agents: read it with the CPU ratio, which moves less. With eight modules compiled, half an hour
later: 8 agents 0.79 (0.73-0.98), real 4.6-5.9x, floor 5.9-6.9x; 2 agents 1.03 (0.91-1.16),
real 21.6-30.7x, floor 19.9-26.5x.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np
from floor_agent import floor_command, write_replays

from platoon.sim.backends.process import run_process
from platoon.sim.config import SimConfig
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.result import RunResult

TRACE_FIELDS = ("x_m", "v_mps", "a_mps2", "throttle", "brake_mps2", "a_des_mps2", "mode")
FLOOR_GOAL_RATIO = 0.75
FLOOR_GOAL_RATE = 10.0  # ... whenever the floor runs above FLOOR_GOAL_ABOVE
FLOOR_GOAL_ABOVE = 15.0


def lockstep_run(
    vehicles: int, seconds: float, replay_of: RunResult | None = None
) -> tuple[dict[str, object], RunResult]:
    """One lockstep run of the real agents, or with ``replay_of`` of floor agents replaying
    that run."""
    # (No wake: a replayed car then moves as it did, whatever the cars behind it do.)
    cfg = msgspec.structs.replace(SimConfig(), vehicles=vehicles, duration_s=seconds, wake=False)
    calibration = calibration_ms()
    with tempfile.TemporaryDirectory() as d:
        command = None
        if replay_of is not None:
            write_replays(replay_of.trace, Path(d) / "replay")
            command = floor_command(Path(d) / "replay")
        t0 = time.perf_counter()
        world0 = resource.getrusage(resource.RUSAGE_SELF)
        agents0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = run_process(cfg, workdir=Path(d), agent_command=command)
        agents1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the agents, once reaped
        world1 = resource.getrusage(resource.RUSAGE_SELF)
        total = time.perf_counter() - t0
    s = summarize(r)
    return {
        "agents": "real" if replay_of is None else "floor",
        "vehicles": vehicles,
        "sim_s": s.sim_s,
        "k_done": r.steps,
        "loop_wall_s": r.wall_s,
        "realtime_factor": s.timing.realtime_factor,
        "total_wall_s_with_startup": total,
        "ticks_per_s": (r.steps + 1) / r.wall_s,
        "collision": s.collision,
        "lockstep_bsm_waits_timed_out": s.v2v.lockstep_bsm_waits_timed_out,
        # CPU seconds, all threads, start-up included (imports, keys, Zenoh sessions): it says
        # how much of the agents' work the floor leaves out, and moves less than wall time.
        "agents_cpu_s": _cpu_s(agents1) - _cpu_s(agents0),
        "world_cpu_s": _cpu_s(world1) - _cpu_s(world0),
        "calibration_ms_before": calibration,
    }, r


def _cpu_s(usage: resource.struct_rusage) -> float:
    return usage.ru_utime + usage.ru_stime


def floor_pair(vehicles: int, seconds: float) -> dict[str, object]:
    """A real lockstep run, then the floor's replay of it: their rate ratio, and whether the
    floor ran the same ticks to the same trace (it replays the same commands)."""
    real, real_run = lockstep_run(vehicles, seconds)
    floor, floor_run = lockstep_run(vehicles, seconds, replay_of=real_run)
    a, b = real_run.trace, floor_run.trace
    return {
        "ratio": float(real["realtime_factor"]) / float(floor["realtime_factor"]),  # type: ignore[arg-type]
        "agents_cpu_ratio": float(real["agents_cpu_s"]) / float(floor["agents_cpu_s"]),  # type: ignore[arg-type]
        "same_ticks": real_run.steps == floor_run.steps and real["sim_s"] == floor["sim_s"],
        "same_trace": all(np.array_equal(getattr(a, f), getattr(b, f)) for f in TRACE_FIELDS),
        "real": real,
        "floor": floor,
    }


def against_floor(vehicles: int, seconds: float, pairs: int) -> dict[str, object]:
    """``pairs`` interleaved pairs (real, floor, real, floor, ...): the ratio's median and
    spread, both rates' medians, and the goals read from them."""
    calibration = calibration_ms()
    runs = [floor_pair(vehicles, seconds) for _ in range(pairs)]
    ratios = [float(p["ratio"]) for p in runs]  # type: ignore[arg-type]
    real = statistics.median(float(p["real"]["realtime_factor"]) for p in runs)  # type: ignore[index]
    floor = statistics.median(float(p["floor"]["realtime_factor"]) for p in runs)  # type: ignore[index]
    ratio = statistics.median(ratios)
    return {
        "vehicles": vehicles,
        "lockstep_s": seconds,
        "ratio_median": ratio,
        "ratio_spread": [min(ratios), max(ratios)],
        # The real agents' CPU over the floor's (per pair, median): > 1 by the control work.
        "agents_cpu_ratio_median": statistics.median(float(p["agents_cpu_ratio"]) for p in runs),  # type: ignore[arg-type]
        "realtime_factor_median": real,
        "floor_realtime_factor_median": floor,
        "goal_ratio_met": ratio >= FLOOR_GOAL_RATIO,
        # Judged on the medians; None when the floor itself is not above 15x.
        "goal_rate_met": real >= FLOOR_GOAL_RATE if floor > FLOOR_GOAL_ABOVE else None,
        "same_ticks_every_pair": all(bool(p["same_ticks"]) for p in runs),
        "same_trace_every_pair": all(bool(p["same_trace"]) for p in runs),
        "calibration_ms_before_after": [calibration, calibration_ms()],
        "pairs": runs,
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
        "sim_s": s.sim_s,
        "realtime_factor": s.timing.realtime_factor,
        "deadline_miss_ratio": s.timing.deadline_miss_ratio,
        "loop_jitter_ms_p99": s.timing.loop_jitter_ms_p99,
        "collision": s.collision,
        "min_gap_m": s.min_gap_m,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lockstep-s", type=float, default=75.0)
    ap.add_argument("--realtime-s", type=float, default=30.0)
    ap.add_argument("--sizes", default="8,16,32")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cpu-only", action="store_true", help="only the lockstep CPU cost")
    ap.add_argument(
        "--floor-only", action="store_true", help="only the lockstep rate against its floor"
    )
    ap.add_argument(
        "--floor-vehicles",
        type=int,
        default=8,
        help="platoon size of the runs against the floor (default 8; smaller platoons put the "
        "floor above 15x on a slow machine, where the 10x goal applies)",
    )
    args = ap.parse_args()
    if args.floor_vehicles < 2:
        ap.error("--floor-vehicles must be at least 2")
    if args.floor_only:
        floor = against_floor(args.floor_vehicles, args.lockstep_s, args.repeat)
        print(json.dumps(floor, indent=2))
        return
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
    floor = against_floor(args.floor_vehicles, args.lockstep_s, args.repeat)
    out: dict[str, object] = {
        "benchmark": "process_sim",
        "lockstep_realtime_factor_median": floor["realtime_factor_median"],
        "lockstep_floor_realtime_factor_median": floor["floor_realtime_factor_median"],
        "lockstep_ratio_to_floor_median": floor["ratio_median"],
        "lockstep_cpu_s_per_sim_s_median": per_s[len(per_s) // 2],
        "cpu": cpu,
        "lockstep_against_floor": floor,
        "calibration_ms_before_after_lockstep": [calibration_before, calibration_ms()],
        "realtime": [],
    }
    for n in (int(x) for x in args.sizes.split(",") if x):
        out["realtime"].append(realtime(n, args.realtime_s))  # type: ignore[attr-defined]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
