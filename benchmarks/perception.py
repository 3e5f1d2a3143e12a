"""Perception's cost (prints JSON).

(a) One perception step, what ``AgentCore`` does with a radar scan before its tracker
(``TrackTable.scan``, the lane boundaries, ``select_target`` and the two baselines,
``select_in_lane_target`` and ``select_on_predicted_path``), with every one of the ESR's 64
slots occupied and both lane lines seen: the median and spread of single steps over many
repetitions, against the goal of 200 us on this machine (issue 11). Beside it, the whole
control cycle with a scan against one without (``AgentCore.step``), as a ratio.

(b) The in-process simulator's vehicle-steps per second on ``curve`` (a road with lanes,
traffic, radar and camera models) against ``sinusoid`` (the straight road's one-track radar),
the same vehicles and duration, runs interleaved in alternating order: the ratio per pair,
its median and spread.

    python benchmarks/perception.py [--reps 20000] [--pairs 5] [--vehicles 4] [--duration 20]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from typing import Any


def _tracks(t_s: float) -> list[Any]:
    """64 objects at 6-170 m, within +-10 deg, closing or opening at up to 3 m/s, each moving
    as an object moves between scans (so that the track table confirms them all)."""
    from platoon.agent.perception import RadarTrack

    out = []
    for slot in range(64):
        rr = -3.0 + 6.0 * (slot % 13) / 12.0
        r0 = 6.0 + 164.0 * slot / 63.0
        angle = -10.0 + 20.0 * ((slot * 7) % 64) / 63.0
        out.append(RadarTrack(r0 + rr * t_s, angle, rr, 3, slot))
    return out


def _lanes() -> tuple[Any, Any]:
    from platoon.agent.perception import LaneLine

    # A 250 m left curve: y = C0 + x^2 / (2 R), the camera's lines 1.75 m either side.
    c2 = 1.0 / (2.0 * 250.0)
    return LaneLine(1.75, 0.0, c2, 0.0, 3, 80.0), LaneLine(-1.75, 0.0, c2, 0.0, 3, 80.0)


def _spread(xs: list[float]) -> dict[str, float]:
    q = statistics.quantiles(xs, n=20)  # 5 % steps
    return {"median": statistics.median(xs), "p5": q[0], "p25": q[4], "p75": q[14], "p95": q[18]}


def perception_step(reps: int) -> dict[str, Any]:
    from platoon.agent.core import AgentConfig
    from platoon.agent.perception import (
        LaneModel,
        TrackTable,
        select_in_lane_target,
        select_on_predicted_path,
        select_target,
    )

    cfg = AgentConfig(vehicle_id=1, predecessor=0)
    period = cfg.sensing.radar_scan_period_s
    table = TrackTable(period)
    lanes = LaneModel(2.0 * cfg.lane_half_width_m)
    left, right = _lanes()
    v, yaw = 25.0, 25.0 / 250.0
    scans = [_tracks(i * period) for i in range(reps + 2)]
    for scan in scans[:2]:  # the objects confirmed
        table.scan(0.0, scan)
    us: list[float] = []
    slot: int | None = None
    confirmed_n = 0
    clock = time.perf_counter_ns
    for i in range(2, reps + 2):
        scan = scans[i]
        t = i * period
        t0 = clock()
        # AgentCore: on_camera, then per scan _perceive's TrackTable.scan and _select
        lanes.update(left, right)
        confirmed = table.scan(t, scan)
        lb, rb, travel, turn = lanes.boundaries(yaw, v)
        tgt = select_target(confirmed, lb, rb, cfg.camera_dx_m, slot, travel, turn)
        select_in_lane_target(confirmed, cfg.lane_half_width_m)
        select_on_predicted_path(confirmed, yaw, v, cfg.lane_half_width_m)
        slot = None if tgt is None else tgt.slot
        us.append((clock() - t0) / 1000.0)
        confirmed_n = len(confirmed)
    return {
        "tracks": 64, "confirmed": confirmed_n, "target_slot": slot, "reps": reps,
        "step_us": _spread(us), "goal_us": 200.0, "meets_goal": statistics.median(us) <= 200.0,
    }  # fmt: skip


def core_cycles(reps: int) -> dict[str, Any]:
    """AgentCore.step with a scan of 64 tracks and both lines against one without, in turn."""
    from platoon.agent.core import AgentConfig, build_agent_core
    from platoon.config import V2VParams
    from platoon.v2v.pki import make_platoon_pki

    cfg = AgentConfig(vehicle_id=1, predecessor=0)
    pki = make_platoon_pki(cfg.platoon, [1])
    me = pki.vehicles[1]
    core = build_agent_core(cfg, V2VParams(sign=False), me, pki.ca.cert, [me.cert], 0)
    core.start_moving(25.0, 0.0)
    left, right = _lanes()
    period_k = round(cfg.sensing.radar_scan_period_s / cfg.control.dt_s)
    with_scan: list[float] = []
    without: list[float] = []
    clock = time.perf_counter_ns
    k = 0
    for _ in range(reps):
        for j in range(period_k):
            t = k * cfg.control.dt_s
            scan = _tracks(t) if j == 0 else None
            t0 = clock()
            if scan is not None:
                core.on_yaw_rate(0.1)
                core.on_camera(left, right)
                core.on_radar(t, scan)
            core.step(k, 25.0, 0.0, 25.0 * t, t_s=t)
            (with_scan if j == 0 else without).append((clock() - t0) / 1000.0)
            k += 1
    ratio = statistics.median(with_scan) / statistics.median(without)
    return {
        "cycle_with_scan_us": _spread(with_scan),
        "cycle_without_scan_us": _spread(without),
        "ratio_median": ratio,
    }


def _rate(scenario: str, vehicles: int, duration_s: float) -> float:
    import msgspec

    from platoon.sim.backends.inproc import run_inproc
    from platoon.sim.config import SimConfig

    cfg = msgspec.structs.replace(
        SimConfig(), vehicles=vehicles, scenario=scenario, duration_s=duration_s,
        backend="inproc",
    )  # fmt: skip
    t0 = time.perf_counter()
    r = run_inproc(cfg)
    return (r.steps + 1) * vehicles / (time.perf_counter() - t0)


def curve_vs_straight(pairs: int, vehicles: int, duration_s: float) -> dict[str, Any]:
    rows = []
    for i in range(pairs):
        order = ("curve", "sinusoid") if i % 2 == 0 else ("sinusoid", "curve")
        got = {name: _rate(name, vehicles, duration_s) for name in order}
        rows.append({**got, "ratio": got["curve"] / got["sinusoid"]})
    ratios = [r["ratio"] for r in rows]
    return {
        "vehicles": vehicles, "sim_s": duration_s,
        "curve_vehicle_steps_per_s_median": statistics.median(r["curve"] for r in rows),
        "sinusoid_vehicle_steps_per_s_median": statistics.median(r["sinusoid"] for r in rows),
        "ratio_median": statistics.median(ratios), "ratio_min": min(ratios),
        "ratio_max": max(ratios), "pairs": rows,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=20000)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    step = perception_step(args.reps)
    cycles = core_cycles(max(1, args.reps // 10))
    sim = curve_vs_straight(args.pairs, args.vehicles, args.duration)
    result = {"benchmark": "perception", "step": step, "core_cycle": cycles, "inproc": sim}
    print(json.dumps(result, indent=2, default=lambda x: None if math.isnan(x) else x))


if __name__ == "__main__":
    main()
