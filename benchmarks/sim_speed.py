"""In-process simulator speed: vehicle-steps per second at 8 and 64 vehicles (prints JSON).

A vehicle-step is one vehicle advanced by one 10 ms control step: perception, V2V delivery,
upper and low-level control, plant integration and recording. The reference point (core
issue): SUMO 1.28 with TraCI runs the same 8-vehicle scenario at 6,700-13,000 vehicle-steps/s on
this 2-core machine (measured 2026-12-16; ``vs_sumo.py`` runs both in one invocation).

    python benchmarks/sim_speed.py [--repeat 3]
    python benchmarks/sim_speed.py --baseline /path/to/other/checkout [--repeat 5]
    python benchmarks/sim_speed.py --baseline /path/to/other/checkout --backend process

``--backend process`` times the lockstep world loop of a process-backend run instead (the
summary's ``timing.vehicle_steps_per_s``: the world and its agent processes, from tick 0 to
the end, without the agents' start), through each tree's own ``platoon-sim``.

With ``--baseline`` each measurement runs in a fresh interpreter, alternating between this
tree and the baseline's (interleaved, so that the machine's drift hits both alike), and the
result is the ratio this/baseline per pair: its median and spread, which is what can be read
on a machine whose speed moves several-fold from hour to hour.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def measure(vehicles: int, scenario: str, duration_s: float, repeat: int) -> dict[str, object]:
    import msgspec

    from platoon.sim.backends.inproc import run_inproc
    from platoon.sim.config import SimConfig

    cfg = msgspec.structs.replace(
        SimConfig(), vehicles=vehicles, scenario=scenario, duration_s=duration_s
    )
    rates = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = run_inproc(cfg)
        wall = time.perf_counter() - t0
        rates.append((r.steps + 1) * vehicles / wall)
    return {
        "vehicles": vehicles,
        "scenario": scenario,
        "sim_s": duration_s,
        "vehicle_steps_per_s_median": statistics.median(rates),
        "vehicle_steps_per_s_all": rates,
        "realtime_factor_median": statistics.median(rates) / vehicles * 0.01,
    }


def one_rate(tree: Path, vehicles: int, duration_s: float) -> float:
    """One run's vehicle-steps/s with ``tree``'s code, in a fresh interpreter."""
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]);"
        "from benchmarks.sim_speed import measure;"
        "print(json.dumps(measure(int(sys.argv[2]), 'paper-idm', float(sys.argv[3]), 1)))"
    )
    if not (tree / "benchmarks" / "sim_speed.py").exists():
        # an older tree without this script's measure(): time its run_inproc directly
        code = (
            "import json, sys, time, msgspec; sys.path.insert(0, sys.argv[1]);"
            "try:\n from platoon.sim.backends.inproc import run_inproc\n"
            "except ImportError:\n from platoon.sim.inproc import run_inproc\n"
            "try:\n from platoon.sim.config import SimConfig\n"
            "except ImportError:\n from platoon.config import SimConfig\n"
            "cfg = msgspec.structs.replace(SimConfig(), vehicles=int(sys.argv[2]),"
            " duration_s=float(sys.argv[3]))\n"
            "t0 = time.perf_counter(); r = run_inproc(cfg); w = time.perf_counter() - t0\n"
            "print(json.dumps({'vehicle_steps_per_s_median': (r.steps + 1) * cfg.vehicles / w}))"
        )
    env = dict(os.environ, PYTHONPATH=str(tree))
    # The tree's own interpreter when it has one (its compiled modules, its editable install).
    own = tree / ".venv" / "bin" / "python"
    python = str(own) if own.exists() else sys.executable
    out = subprocess.run(
        [python, "-c", code, str(tree), str(vehicles), str(duration_s)],
        capture_output=True, text=True, check=True, env=env, cwd=tree,
    )  # fmt: skip
    return float(json.loads(out.stdout.strip().splitlines()[-1])["vehicle_steps_per_s_median"])


def one_process_rate(tree: Path, vehicles: int, duration_s: float) -> float:
    """One process-backend lockstep run's vehicle-steps/s with ``tree``'s own ``platoon-sim``."""
    out = subprocess.run(
        [str(tree / ".venv" / "bin" / "platoon-sim"), "--backend", "process", "--vehicles",
         str(vehicles), "--duration", str(duration_s), "--json"],
        capture_output=True, text=True, check=True, cwd=tree,
    )  # fmt: skip
    return float(json.loads(out.stdout)["timing"]["vehicle_steps_per_s"])


def compare(
    baseline: Path, repeat: int, vehicles: int, duration_s: float, backend: str = "inproc"
) -> dict[str, object]:
    rate = one_process_rate if backend == "process" else one_rate
    pairs = []
    for i in range(repeat):
        # alternate which goes first, so that neither always runs on a warmer machine
        first, second = (HERE, baseline) if i % 2 == 0 else (baseline, HERE)
        a = rate(first, vehicles, duration_s)
        b = rate(second, vehicles, duration_s)
        this, base = (a, b) if first == HERE else (b, a)
        pairs.append({"this": this, "baseline": base, "ratio": this / base})
    ratios = [p["ratio"] for p in pairs]
    return {
        "backend": backend,
        "vehicles": vehicles,
        "sim_s": duration_s,
        "ratio_median": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "pairs": pairs,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", type=Path, help="another checkout to compare with, interleaved")
    ap.add_argument("--backend", choices=["inproc", "process"], default="inproc",
                    help="with --baseline: which backend's loop to compare")  # fmt: skip
    args = ap.parse_args()
    if args.baseline is not None:
        seconds = 20.0 if args.backend == "process" else 30.0
        result = compare(args.baseline.resolve(), args.repeat, 8, seconds, args.backend)
        print(json.dumps({"benchmark": "sim_speed", "baseline": str(args.baseline), **result},
                         indent=2))  # fmt: skip
        return
    results = [
        measure(8, "paper-idm", 75.0, args.repeat),
        measure(64, "paper-idm", 75.0, args.repeat),
    ]
    print(json.dumps({"benchmark": "sim_speed", "backend": "inproc", "results": results}, indent=2))


if __name__ == "__main__":
    main()
