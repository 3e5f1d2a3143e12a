"""``platoon-experiment energy``: what each position of a platoon saves in the others' wake.

For each gap (``--gaps-m``) or time headway (``--headways``) it runs the platoon of
``--vehicle-models`` in-process at ``--speed-kmh`` on a flat road (a kinematic first vehicle
cruising at that speed; the followers at the policy's gap for it, formed from the start), and
compares each vehicle's fuel with the same vehicle driving alone on the same speed trace (its own
motion in the run without the wake: ``platoon.sim.outputs.energy``): the saving in percent,
100 (1 - platoon / alone), per position front to back.

The gaps asked are those of the air, not of the safety model: a research run, the headway floor
off (``promises_given_up`` in every run), so that 5 m at 85 km/h (0.13 s) is held as asked; the
TTC layer stays on. A gap G holds the time headway (G - s0) / v at the cruising speed v.

``--json`` prints ``{"vehicle_models": [...], "speed_kmh": ..., "rows": [{"gap_m": ...,
"headway_s": ..., "savings_pct": [leader, second, ...], "fuel_l_per_100km": [...],
"fuel_alone_l_per_100km": [...], "drag_ratio_mean": [...]}, ...]}``; ``--out DIR`` writes
``energy.csv`` (one row per gap and position) and ``energy.png`` (the saving against the gap,
one line per position).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import msgspec

from platoon.cmdline import finite, finite_list
from platoon.errors import ConfigError
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import SimConfig, car_models
from platoon.sim.outputs.energy import VehicleEnergy
from platoon.sim.outputs.metrics import summarize
from platoon.sim.scene.profiles import SinusoidLeader
from platoon.sim.scene.scenarios import Scenario
from platoon.units import kmh_to_mps

DURATION_S = 60.0


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    p = subparsers.add_parser(
        "energy",
        help="each position's fuel saving in the platoon against driving alone",
        description="Each position's fuel saving in the platoon's wake against the same vehicle "
        "alone on the same speed trace, at a set of gaps or headways.",
    )
    p.add_argument(
        "--vehicle-models", required=True, metavar="M[,M...]",
        help="the platoon front to back (platoon-sim's --vehicle-models): one name per vehicle",
    )  # fmt: skip
    p.add_argument("--speed-kmh", type=finite, default=85.0, help="cruising speed (default 85)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--gaps-m", type=finite_list, metavar="G[,G...]", help="gaps (m)")
    what.add_argument("--headways", type=finite_list, metavar="H[,H...]", help="time headways (s)")
    p.add_argument("--duration", type=finite, default=DURATION_S, help="simulated s per run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--out", type=Path, help="write energy.csv and energy.png here")
    p.set_defaults(run=run)


def run_config(models: list[str], headway_s: float, duration_s: float, seed: int) -> SimConfig:
    base = SimConfig(
        vehicles=len(models), vehicle_models=models, duration_s=duration_s, seed=seed,
        backend="inproc",
    )  # fmt: skip
    up = msgspec.structs.replace(base.control.upper, headway_s=headway_s, headway_floor=False)
    return msgspec.structs.replace(base, control=msgspec.structs.replace(base.control, upper=up))


def measure(
    models: list[str], speed_mps: float, headway_s: float, duration_s: float, seed: int
) -> list[VehicleEnergy]:
    """Every vehicle's energy in one run of the platoon at ``headway_s``."""
    cfg = run_config(models, headway_s, duration_s, seed)
    scenario = Scenario("cruise", SinusoidLeader(speed_mps, 0.0, 0.2, 0.0), duration_s, speed_mps)
    s = summarize(run_inproc(cfg, scenario))
    if s.collision:
        raise ConfigError(f"energy: the platoon collided at headway {headway_s:.3f} s")
    return s.energy


def saving_pct(e: VehicleEnergy) -> float | None:
    if e.fuel_l_per_100km is None or not e.fuel_alone_l_per_100km:
        return None
    return 100.0 * (1.0 - e.fuel_l_per_100km / e.fuel_alone_l_per_100km)


def run(args: argparse.Namespace) -> int:
    models = [m.strip() for m in args.vehicle_models.split(",")]
    if len(models) < 2:
        raise ConfigError("--vehicle-models: a platoon needs two vehicles or more")
    cfg = run_config(models, 1.0, args.duration, args.seed)
    car_models(cfg)  # (unknown names: a ConfigError naming the known ones)
    if args.speed_kmh <= 0.0:
        raise ConfigError(f"--speed-kmh: expected > 0, got {args.speed_kmh:g}")
    v = kmh_to_mps(args.speed_kmh)
    s0 = cfg.control.upper.standstill_m
    if args.gaps_m is not None:
        bad = [g for g in args.gaps_m if g <= s0]
        if bad:
            raise ConfigError(f"--gaps-m: {bad[0]:g} m is not beyond the standstill {s0:g} m")
        points = [(g, (g - s0) / v) for g in args.gaps_m]
    else:
        if min(args.headways) <= 0.0:
            raise ConfigError(f"--headways: expected > 0, got {min(args.headways):g}")
        points = [(s0 + h * v, h) for h in args.headways]
    rows = []
    for gap, h in points:
        energy = measure(models, v, h, args.duration, args.seed)
        rows.append({
            "gap_m": gap, "headway_s": h,
            "savings_pct": [saving_pct(e) for e in energy],
            "fuel_l_per_100km": [e.fuel_l_per_100km for e in energy],
            "fuel_alone_l_per_100km": [e.fuel_alone_l_per_100km for e in energy],
            "drag_ratio_mean": [e.drag_ratio_mean for e in energy],
        })  # fmt: skip
    result = {"vehicle_models": models, "speed_kmh": args.speed_kmh, "rows": rows}
    if args.out is not None:
        write_outputs(args.out, result)
    if args.json:
        print(json.dumps(result))
    else:
        for r in rows:
            pct = ", ".join("-" if p is None else f"{p:.1f}" for p in r["savings_pct"])
            print(f"gap {r['gap_m']:6.1f} m ({r['headway_s']:.3f} s): saving % {pct}")
    sys.stdout.flush()
    return 0


def write_outputs(out: Path, result: dict[str, Any]) -> None:
    """energy.csv and energy.png in ``out`` (module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    models = result["vehicle_models"]
    with (out / "energy.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["gap_m", "headway_s", "position", "model", "saving_pct",
                    "fuel_l_per_100km", "fuel_alone_l_per_100km", "drag_ratio_mean"])  # fmt: skip
        for r in result["rows"]:
            for i, m in enumerate(models):
                w.writerow([
                    r["gap_m"], r["headway_s"], i, m, r["savings_pct"][i],
                    r["fuel_l_per_100km"][i], r["fuel_alone_l_per_100km"][i],
                    r["drag_ratio_mean"][i],
                ])  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    gaps = [r["gap_m"] for r in result["rows"]]
    for i, m in enumerate(models):
        ax.plot(gaps, [r["savings_pct"][i] for r in result["rows"]], marker="o",
                label=f"{i}: {m}" + (" (leader)" if i == 0 else ""))  # fmt: skip
    ax.set_xlabel("gap (m)")
    ax.set_ylabel("fuel saving against alone (%)")
    ax.set_title(f"{', '.join(models)} at {result['speed_kmh']:g} km/h")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "energy.png", dpi=120)
    plt.close(fig)
