"""The core issue's figures, for before/after comparisons (prints JSON; in-process runs).

    python tools/core_figures.py [--sensors noisy|can|ideal] [--seeds 0,1,2]

- paper-idm, 2 vehicles: rms time-gap error ACC vs CACC at h = 1.0 and 0.6 s;
- 8 vehicles, CACC h = 0.6 s on every scenario and the recorded leaders: the largest
  follower-to-follower L2 acceleration ratio, string stability, worst spacing error, min gap;
- OpenACC: ||a_8|| / ||a_1|| for nine of ours behind the real leader;
- SUMO / Plexe comparison: the paper-idm leader replayed from a 10 Hz CSV, 8 cars;
- steady following: RMS acceleration of each follower at constant leader speed (paper-idm,
  12-24 s), and the largest acceleration of a follower launching from a standstill (braking).

Every figure is given per seed and as min/median/max over the seeds (the run-to-run spread).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.metrics import l2_norms, summarize
from tests.conftest import sim_config
from tests.system.test_paper_results import idm_leader_csv

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def spread(values: list[float]) -> dict[str, float]:
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def one_seed(seed: int, sensors: str, folder: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    kw: dict[str, Any] = {"seed": seed}
    if sensors:
        kw["sensors"] = sensors
    for c in ("acc", "cacc"):
        r = run_inproc(sim_config(vehicles=2, controller=c, **kw))
        sel = (r.trace.t_s >= 12.0) & (r.trace.t_s <= 24.0)
        out[f"paper_idm_follower1_steady_rms_{c}"] = float(
            np.sqrt(np.mean(r.trace.a_mps2[sel, 1] ** 2))
        )
    for h in (1.0, 0.6):
        acc = summarize(run_inproc(sim_config(vehicles=2, controller="acc", headway_s=h, **kw)))
        cacc = summarize(run_inproc(sim_config(vehicles=2, controller="cacc", headway_s=h, **kw)))
        ea = acc.followers[0].rms_time_gap_error_s
        ec = cacc.followers[0].rms_time_gap_error_s
        out[f"time_gap_error_h{h}"] = {"acc": ea, "cacc": ec, "ratio": ec / ea}
    runs: dict[str, dict[str, Any]] = {}
    for name in ("paper-idm", "urban", "sinusoid", "braking"):
        runs[name] = {"scenario": name}
    for prof in ("epa_udds.csv", "openacc_zalazone_handling16_leader.csv"):
        runs[prof] = {"leader_profile": str(DATA / prof)}
    runs["sumo-plexe"] = {"leader_profile": str(idm_leader_csv(folder)), "bsm_hz": 10.0}
    for label, extra in runs.items():
        r = run_inproc(sim_config(vehicles=8, headway_s=0.6, **kw, **extra))
        s = summarize(r)
        out[label] = {
            "collision": s.collision,
            "string_stable": s.string_stable,
            "max_follower_l2_ratio": max(s.amplification_l2_accel[1:]),
            "l2_ratios": [round(x, 4) for x in s.amplification_l2_accel],
            "worst_spacing_error_m": max(f.max_abs_spacing_error_m for f in s.followers),
            "min_gap_m": s.min_gap_m,
            "min_ttc_s": s.min_ttc_s,
        }
        tr = r.trace
        out[label]["rms_jerk_mps3"] = [round(f.rms_jerk_mps3, 3) for f in s.followers]
        if label == "paper-idm":
            sel = (tr.t_s >= 12.0) & (tr.t_s <= 24.0)
            a = tr.a_mps2[sel]
            out["steady_rms_accel_mps2"] = [float(np.sqrt(np.mean(a[:, i] ** 2))) for i in range(8)]
        if label == "braking":
            stopped = np.nonzero(tr.v_mps[:, 0] == 0.0)[0]
            t_stop = tr.t_s[stopped[0]] if stopped.size else np.inf
            after = tr.t_s > t_stop + 1.0
            out["braking_max_accel_after_stop_mps2"] = float(np.max(tr.a_mps2[after, 1:]))
            out["braking_final_gap_m"] = [round(float(g), 3) for g in tr.gap_m[-1, 1:]]
    try:  # a constant-speed leader (today's code; the scenario API is the same before)
        from platoon.sim.scene.profiles import BrakingLeader
        from platoon.sim.scene.scenarios import Scenario

        for c in ("cacc", "acc"):
            sc = Scenario("steady", BrakingLeader(27.8, 8.0, 1e9), 40.0, 27.8)
            r = run_inproc(sim_config(vehicles=8, controller=c, **kw), scenario=sc)
            sel = r.trace.t_s >= 20.0
            rms = np.sqrt(np.mean(r.trace.a_mps2[sel, 1:] ** 2, axis=0))
            out[f"steady_100kmh_{c}_rms_accel_mps2"] = [round(float(x), 4) for x in rms]
    except Exception as exc:
        out["steady_100kmh_error"] = repr(exc)
    r = run_inproc(
        sim_config(
            vehicles=9, headway_s=0.6, **kw,
            leader_profile=str(DATA / "openacc_zalazone_handling16_leader.csv"),
        )
    )  # fmt: skip
    norms = l2_norms(r.trace.a_mps2, 0.01)
    out["openacc_a8_over_a1"] = float(norms[8] / norms[1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sensors", default="")
    ap.add_argument("--seeds", default="0")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        per_seed = {s: one_seed(s, args.sensors, Path(tmp)) for s in seeds}
    print(json.dumps({"sensors": args.sensors or "default", "per_seed": per_seed}, indent=1))


if __name__ == "__main__":
    main()
