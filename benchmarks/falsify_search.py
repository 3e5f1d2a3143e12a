"""platoon-experiment falsify: how fast it finds a collision and how fast it runs (prints JSON).

    python benchmarks/falsify_search.py [--part first-collision|per-evaluation|workers|all]

- ``first-collision``: with the headway floor off at h = 0.2 s, the evaluations each search
  seed needs to its first collision (min gap <= 0), on 4 and 8 cars, within ``--budget``
  (default 48), the fault kinds ``--faults`` (default all); one local cluster of two worker
  processes for all of them.
- ``per-evaluation``: the wall time of one evaluation of the default box on 8 cars (the
  floor on, the headway and the faults searched), run one after another in this process, and
  the simulated time it covers.
- ``workers``: the same small default search (8 cars, ``--budget``) as the command runs it,
  alternately with ``--workers 1`` and ``--workers 2``, ``--repeat`` times each (interleaved, so
  that the machine's drift hits both alike): the wall time of the command (its cluster's start
  included) and of its search, their medians and spreads, the speed-up per pair and of the
  medians, whether both found the same worst case, and an estimate of the 2,000-evaluation
  default search from the 2-worker rate.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np


def first_collision(budget: int, seeds: int, faults: tuple[str, ...]) -> dict[str, Any]:
    from platoon.experiments.cluster import dask_client
    from platoon.experiments.falsify import Space, search

    out: dict[str, Any] = {"budget": budget, "headway_s": 0.2, "headway_floor": False}
    out["fault_kinds"] = list(faults)
    with dask_client(None, 2) as (client, _):
        for vehicles in (4, 8):
            space = Space(vehicles=vehicles, fault_kinds=faults, headway_s=0.2, headway_floor=False)
            runs = []
            for seed in range(seeds):
                s = search(space, "min_gap_m", budget, client, seed)
                worst = s.worst
                runs.append(
                    {
                        "search_seed": seed,
                        "first_collision_evaluation": s.first_collision(),
                        "collisions": sum(e.value <= 0.0 for e in s.evaluations),
                        "worst_min_gap_m": worst.value,
                        "worst_faults": list(space.case(worst.x).faults),
                        "wall_s": s.wall_s,
                    }
                )
            firsts = [r["first_collision_evaluation"] for r in runs]
            found = [f for f in firsts if f is not None]
            out[f"vehicles_{vehicles}"] = {
                "runs": runs,
                "found": f"{len(found)}/{len(firsts)}",
                "first_collision_median": statistics.median(found) if found else None,
                "first_collision_max": max(found) if found else None,
            }
    return out


def per_evaluation(n: int) -> dict[str, Any]:
    from platoon.experiments.falsify import Space, run_case

    space = Space(vehicles=8)
    rng = np.random.default_rng(2027)
    cases = []
    for _ in range(n + 1):
        x = [rng.integers(d.lo, d.hi + 1) if d.integer else rng.uniform(d.lo, d.hi)
             for d in space.dims]  # fmt: skip
        cases.append(space.case(x))
    run_case(space, cases[0])  # imports and first-call costs, as a worker pays once
    walls, sims = [], []
    for case in cases[1:]:
        t0 = time.perf_counter()
        summary = run_case(space, case)
        walls.append(time.perf_counter() - t0)
        sims.append(summary.sim_s)
    return {
        "vehicles": 8,
        "evaluations": n,
        "wall_s_median": statistics.median(walls),
        "wall_s_min": min(walls),
        "wall_s_max": max(walls),
        "wall_s_mean": statistics.fmean(walls),
        "sim_s_mean": statistics.fmean(sims),
        "wall_per_sim_s": sum(walls) / sum(sims),
    }


def _spread(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def workers(budget: int, repeat: int) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "platoon.experiments.main", "falsify", "--budget", str(budget)]
    cmd += ["--vehicles", "8", "--json"]
    walls: dict[int, list[float]] = {1: [], 2: []}
    searches: dict[int, list[float]] = {1: [], 2: []}
    worst: dict[int, list[Any]] = {1: [], 2: []}
    for _ in range(repeat):
        for n in (1, 2):
            t0 = time.perf_counter()
            p = subprocess.run([*cmd, "--workers", str(n)], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                raise SystemExit(p.stderr)
            summary = json.loads(p.stdout)
            walls[n].append(wall)
            searches[n].append(summary["wall_s"])
            worst[n].append(summary["worst"])
    rate2 = budget / statistics.median(searches[2])  # evaluations per second, 2 workers
    return {
        "vehicles": 8,
        "budget": budget,
        "repeat": repeat,
        "command_wall_s": {str(n): _spread(w) for n, w in walls.items()},
        "search_wall_s": {str(n): _spread(w) for n, w in searches.items()},
        "search_wall_s_all": {str(n): w for n, w in searches.items()},
        "speedup_search_per_pair": [a / b for a, b in zip(searches[1], searches[2], strict=True)],
        "speedup_search_of_medians": statistics.median(searches[1])
        / statistics.median(searches[2]),
        "speedup_command_of_medians": statistics.median(walls[1]) / statistics.median(walls[2]),
        "same_worst_case_1_and_2_workers": all(w == worst[1][0] for w in worst[1] + worst[2]),
        "worst_min_gap_m": worst[2][0]["min_gap_m"],
        "worst_faults": worst[2][0]["faults"],
        "estimated_2000_evaluations_2_workers_s": 2000 / rate2,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--part", choices=["first-collision", "per-evaluation", "workers", "all"], default="all"
    )
    p.add_argument("--budget", type=int, default=48)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--faults", default="none,v2v-blackout,kill-agent", help="first-collision's")
    p.add_argument("--evaluations", type=int, default=20)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    out: dict[str, Any] = {"measured": time.strftime("%Y-%m-%d %H:%M")}
    if a.part in ("first-collision", "all"):
        out["first_collision"] = first_collision(a.budget, a.seeds, tuple(a.faults.split(",")))
    if a.part in ("per-evaluation", "all"):
        out["per_evaluation"] = per_evaluation(a.evaluations)
    if a.part in ("workers", "all"):
        out["workers"] = workers(a.budget, a.repeat)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
