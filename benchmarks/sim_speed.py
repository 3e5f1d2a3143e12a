"""In-process simulator speed: vehicle-steps per second at 8 and 64 vehicles (prints JSON).

A vehicle-step is one vehicle advanced by one 10 ms control step: perception, V2V delivery,
upper and low-level control, plant integration and recording. The reference point (core
issue): SUMO 1.28 with TraCI runs the same 8-vehicle scenario at about 25,000 vehicle-steps/s
on this 2-core machine.

    python benchmarks/sim_speed.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import msgspec

from platoon.sim.config import SimConfig
from platoon.sim.inproc import run_inproc


def measure(vehicles: int, scenario: str, duration_s: float, repeat: int) -> dict[str, object]:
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    results = [
        measure(8, "paper-idm", 75.0, args.repeat),
        measure(64, "paper-idm", 75.0, args.repeat),
    ]
    print(json.dumps({"benchmark": "sim_speed", "backend": "inproc", "results": results}, indent=2))


if __name__ == "__main__":
    main()
