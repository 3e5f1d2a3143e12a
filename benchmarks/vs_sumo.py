"""The in-process simulator against SUMO 1.28 + TraCI, side by side on one trace (prints JSON).

The peer is ``shared/peers/sumo_platoon.py`` (beside the repository; see its README): SUMO with
Plexe's Ploeg CACC (``--model PLOEG``) on its ``steps`` trace (an IDM-like leader, 20 -> 25 km/h
-> stop), 8 cars, h = 0.6 s, step 0.01 s, Plexe's beaconing at 10 Hz with no delay or loss. Ours
replays the leader speed the peer wrote (``leader_profile.csv``) with ``--leader-profile``, the
same 8 cars and headway, BSMs at the peer's 10 Hz, noisy sensors and signed BSMs (the defaults).

Runs are interleaved (SUMO, ours, SUMO, ours, ...), each in a fresh process, so that the
machine's drift (several-fold from hour to hour on this VM) hits both alike; five pairs by
default. Ours uses seed = run index, so the spread includes the sensor noise.

Speed, timed the same way for both: vehicle-steps per second of the simulation loop alone,
(steps + 1) * vehicles / loop wall time, 12,001 steps of 8 vehicles here.
- SUMO: the peer's ``timing.vehicle_steps_per_s``, wall time of its TraCI loop (subscription
  reads, beacons, ``setSpeed``, ``simulationStep``), after SUMO started and the vehicles were
  inserted; without the network build, SUMO's start-up and the metrics.
- ours: ``platoon-sim --json``'s ``timing.vehicle_steps_per_s``, wall time of
  ``run_inproc``'s step loop (sensing, every agent's core, signing and verifying every BSM,
  plants, recording), after the keys and agents were made; without imports and the summary.
The speed ratio is ours / SUMO per pair; its median and spread (min, max) over the pairs.

L2 ratio, computed the same way for both from per-vehicle acceleration: with
||a_i||_2 = sqrt(sum_k a_i(k)^2 dt) over every recorded step of the run (k = 0..12,000), the
follower-to-follower ratio is max over followers i = 2..N-1 of ||a_i||_2 / ||a_(i-1)||_2 (the
first follower against the leader is left out: the leader's acceleration is not measured alike
in the two simulators). Below 1: string stable in this sense; lower is better. SUMO's comes from
its time-series CSV (acceleration to 1e-5 m/s^2, SUMO's own ``VAR_ACCELERATION``), ours from
the run summary's per-follower RMS acceleration (equal sample counts, so RMS ratios are the L2
ratios). Each is checked against the simulator's own figures (the peer's per-follower
``rms_accel_mps2``, rounded to 1e-4; our ``amplification_l2_accel``).

    python benchmarks/vs_sumo.py [--runs 5] [--sensors noisy|can|ideal] [--peer PATH]
                                 [--baseline DIR]

``--baseline DIR`` runs another checkout's simulator too, in every pair (after SUMO, before or
after ours in turn), so that old and new are read against the same SUMO runs.

Measured here (2026-12-16, five pairs, noisy and signed): ours / SUMO 1.44 (0.97-2.04) before
the frame checks and the radio's screening landed, 1.14 (1.07-1.51) after, SUMO at 6,700-12,600
vehicle-steps/s. 2026-12-17, after the step's overheads were cut (every summary the same to the
digit), ten pairs with ``--baseline`` at load average 7-9 on this 2-core VM: ours / SUMO 1.24
(0.90-2.22), the old code's 1.09 (0.91-2.34) in the same pairs, SUMO at 5,800-9,500
vehicle-steps/s; ours / old 1.07 (0.86-1.40) in wall time, 1.15 (0.93-1.41) in the loop's CPU
time (eight more interleaved pairs, the machine's load moving it less). Where our loop's time
goes (py-spy): ECDSA P-256 verification 16 % and signing 10 % (OpenSSL's own work, 74 and 28 us
apiece here: 8,400 checks and 9,608 signatures a run; a quarter of the loop, 38 % of its
instructions), the agent's cycle and controllers (``core``, ``controller``, ``lowlevel``) about
17 %, its perception 15 %, sensing and the DBC's quantisation 9 %, the plants and the leader 7 %.
L2: Plexe Ploeg 0.98935 in every run; ours 0.9954 (0.9937-0.9980) noisy, 0.98857 noise-free
(``--sensors ideal``). Neither goal (2x; below the peer by more than the spread, with noise) is
met.

Each pair also runs both sides pinned to one CPU (``--cpu``; ``--free-only`` skips it): SUMO +
TraCI is two processes in ping-pong over a socket, and its rate moves with where the scheduler
puts them far more than ours (one process) does: 5,500-8,200 vehicle-steps/s on an idle VM,
12,300-13,500 beside a niced job, 13,400-18,500 pinned, minutes apart on 2026-12-17. 2026-12-17
later, after the floor search was shared, the link report made cheap and four modules compiled
by mypyc (``platoon/native.py``; callgrind: 2.143 M instructions per step before, 1.694 M
after, every summary the same to the digit), five pairs with ``--baseline`` (the session's
starting code) at load average 1-2: ours / SUMO 1.47 (1.40-1.90) free and 1.52 (1.31-2.01) on
one CPU; the old code's 1.30 (1.12-1.48) free in the same pairs; ours / old 1.24 (1.12-1.31)
free, 1.30 (1.15-1.70) on one CPU; SUMO at 11,600-15,700 free, 12,500-19,600 on one CPU. With
eight modules compiled (1.614 M instructions per step), five more pairs half an hour later:
1.58 (1.18-2.16) free, 1.24 (1.22-1.25) on one CPU; ours / old 1.53 (1.33-2.04) free, 1.44
(1.16-1.85) on one CPU; SUMO at 11,400-16,000 free, 14,000-19,800 on one CPU. Still short of
2x.

Where the noisy L2 comes from (2026-12-17, 5f44f1b, seeds 0-4 in process, median (min-max)):
noisy 0.99537 (0.99370-0.99805); ideal 0.98896 (every seed); ``sensors = "can"``
(quantisation only, the filters and the 20 Hz radar kept) 0.99025. One sensor's noise off at a
time: the radar's range 0.99047 (0.98984-0.99121), all of the radar's 0.99064; its range rate,
the accelerometer's noise or bias, the wheel speed, GNSS: 0.9949-0.9957, none outside the
noisy spread. One path of the agent fed the truth instead (a scratch patch of the in-process
run): the gap the controller uses 0.99051 (0.98942-0.99062), the same only while the own
speed is below 0.5 m/s 0.99080 (0.98965-0.99150), only above it 0.99447; the range rate, the
BSM's acceleration in the feedforward, the own acceleration (low-level loop, h a term), the own
speed, the tracker's own-acceleration input: 0.9939-0.9962, no gain. So the excess is the
standing start, not the cruise: the platoon starts from standstill at t = 0 and each car waits
for the gap estimate (``gap >= s0`` to leave the hold, the spacing law's kP e against the
0.3 m/s^2 start threshold); that estimate is the mean of the radar's scans so far (the tracker
is at sigma / sqrt(N) there, ``tests/agent/test_perception.py``), 2-4 cm off when the cars start
0.1-3.2 s in, and a car that starts 0.1-0.5 s late launches harder (1.1-1.4 m/s^2 against 0.7).
In the cruise the tracker's gap error is 3-7 mm and adds nothing measurable. The same trace
after 5 s more of standing (100 more scans to average): noisy 0.99065 (0.99011-0.99453),
ideal 0.98865. The BSM's
acceleration folded into the tracker's cruise model (as a measurement, or as its known target
acceleration) changed nothing (0.99560, 0.99569); starting on the gap's estimate less strictly
(leaving the hold and the no-creep rule when the car ahead departs) 0.99648 (0.99187-0.99695),
a conservative room in the approach envelope 1.00148: neither kept. The goal cannot be met on
this trace with the sensors' noise: quantisation alone (``can``) is 0.99025, above Plexe's.

SUMO and netconvert are found in this interpreter's ``bin`` (PyPI ``eclipse-sumo``: the
``bench`` extra) or on PATH. A missing peer or SUMO is one line and exit status 2.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from platoon.cmdline import Parser

HERE = Path(__file__).resolve().parents[1]
DEFAULT_PEER = HERE.parent / "shared" / "peers" / "sumo_platoon.py"
VEHICLES = 8
HEADWAY_S = 0.6
STEP_S = 0.01
BSM_HZ = 10.0  # the peer's --beacon-interval 0.1 s


class BenchError(Exception):
    """Something the benchmark needs is missing: one line, exit status 2."""


def follower_l2_ratio(rms_accel_mps2: Sequence[float]) -> float:
    """max over i = 2..N-1 of ||a_i|| / ||a_(i-1)||, from per-vehicle RMS accelerations indexed
    by vehicle (0 = leader); equal sample counts make RMS ratios equal to L2-norm ratios."""
    return max(rms_accel_mps2[i] / rms_accel_mps2[i - 1] for i in range(2, len(rms_accel_mps2)))


def peer_rms_accel(timeseries_csv: Path, vehicles: int) -> list[float]:
    """Per-vehicle RMS acceleration from the peer's time-series CSV (t,id,idx,...,accel,...)."""
    sums = [0.0] * vehicles
    counts = [0] * vehicles
    with timeseries_csv.open(newline="") as f:
        for row in csv.DictReader(f):
            i = int(row["idx"])
            a = float(row["accel"])
            sums[i] += a * a
            counts[i] += 1
    if min(counts) == 0 or len(set(counts)) != 1:
        raise BenchError(f"{timeseries_csv}: uneven samples per vehicle {counts}")
    return [math.sqrt(s / c) for s, c in zip(sums, counts, strict=True)]


def _pinned(cpu: int | None) -> Callable[[], None] | None:
    """A child's start-up that pins it (and what it starts: SUMO under TraCI) to one CPU."""
    if cpu is None:
        return None
    return lambda: os.sched_setaffinity(0, {cpu})


def run_peer(
    peer: Path, out_dir: Path, env: dict[str, str], cpu: int | None = None
) -> dict[str, Any]:
    cmd = [
        sys.executable,
        str(peer),
        "--vehicles",
        str(VEHICLES),
        "--model",
        "PLOEG",
        "--headway",
        str(HEADWAY_S),
        "--profile",
        "steps",
        "--step-length",
        str(STEP_S),
        "--out-dir",
        str(out_dir),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, preexec_fn=_pinned(cpu))
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise BenchError(f"the SUMO peer failed (exit {p.returncode}): {last}")
    s = json.loads(p.stdout)
    rms = peer_rms_accel(out_dir / "timeseries.csv", VEHICLES)
    ratio = follower_l2_ratio(rms)
    # The same statistic from the peer's own per-follower RMS (rounded to 1e-4 m/s^2).
    own = follower_l2_ratio([math.nan] + [f["rms_accel_mps2"] for f in s["followers"]])
    if abs(ratio - own) > 1e-3:
        raise BenchError(f"peer L2 ratio {ratio:.4f} from its CSV, {own:.4f} from its JSON")
    return {
        "vehicle_steps_per_s": s["timing"]["vehicle_steps_per_s"],
        "loop_wall_s": s["timing"]["wall_s_sim_loop"],
        "steps": s["timing"]["steps"],
        "l2_ratio": ratio,
        "max_abs_spacing_error_m": s["worst"]["max_abs_spacing_error_m"],
        "collision": s["collision"],
    }


def leader_profile(peer_csv: Path, ours: Path) -> None:
    """The peer's ``time,speed`` CSV (CRLF) as ours reads it: ``time_s,speed_mps``."""
    rows = list(csv.reader(peer_csv.read_text().splitlines()))
    if rows[0][:2] != ["time", "speed"]:
        raise BenchError(f"{peer_csv}: expected a time,speed header, got {rows[0]}")
    ours.write_text("time_s,speed_mps\n" + "".join(f"{r[0]},{r[1]}\n" for r in rows[1:] if r))


def run_ours(
    profile: Path,
    seed: int,
    sensors: str,
    work: Path,
    env: dict[str, str],
    tree: Path = HERE,
    cpu: int | None = None,
) -> dict[str, Any]:
    """One run of ``tree``'s in-process simulator (this checkout's, or a baseline's)."""
    env = dict(env, PYTHONPATH=str(tree))
    cmd = [
        sys.executable,
        "-m",
        "platoon.sim.main",
        "--backend",
        "inproc",
        "--leader-profile",
        str(profile),
        "--vehicles",
        str(VEHICLES),
        "--headway",
        str(HEADWAY_S),
        "--bsm-hz",
        str(BSM_HZ),
        "--seed",
        str(seed),
        "--json",
    ]
    if sensors != "noisy":
        toml = work / f"sensors-{sensors}.toml"
        toml.write_text(f'sensors = "{sensors}"\n')
        cmd += ["--config", str(toml)]
    p = subprocess.run(
        cmd, capture_output=True, text=True, env=env, cwd=tree, preexec_fn=_pinned(cpu)
    )
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise BenchError(f"platoon-sim failed (exit {p.returncode}): {last}")
    s = json.loads(p.stdout)
    rms = [math.nan] + [f["rms_accel_mps2"] for f in s["followers"]]
    ratio = follower_l2_ratio(rms)
    own = max(s["amplification_l2_accel"][1:])
    if not math.isclose(ratio, own, rel_tol=1e-9):
        raise BenchError(f"our L2 ratio {ratio} differs from the summary's {own}")
    if s["v2v"]["rejected"] or s["v2v"]["received"] != s["v2v"]["sent"]:
        raise BenchError(f"BSMs lost or rejected in a clean run: {s['v2v']}")
    return {
        "seed": seed,
        "vehicle_steps_per_s": s["timing"]["vehicle_steps_per_s"],
        "loop_wall_s": s["timing"]["wall_s"],
        "steps": round(s["sim_s"] / STEP_S) + 1,
        "l2_ratio": ratio,
        "max_abs_spacing_error_m": max(f["max_abs_spacing_error_m"] for f in s["followers"]),
        "collision": s["collision"],
        "bsms_signed_and_verified": s["v2v"]["received"],
    }


def spread(xs: Sequence[float]) -> dict[str, float]:
    return {
        "median": statistics.median(xs),
        "min": min(xs),
        "max": max(xs),
        "spread": max(xs) - min(xs),
    }


def compare(
    runs: int, sensors: str, peer: Path, baseline: Path | None = None, cpu: int | None = None
) -> dict[str, Any]:
    if not peer.is_file():
        raise BenchError(f"no SUMO peer at {peer} (give --peer PATH)")
    if baseline is not None and not (baseline / "platoon" / "sim" / "inproc.py").is_file():
        raise BenchError(f"--baseline {baseline}: not a checkout of this project")
    env = dict(os.environ)
    # eclipse-sumo puts sumo and netconvert beside this interpreter; the peer looks on PATH.
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    if shutil.which("sumo", path=env["PATH"]) is None:
        raise BenchError("no sumo binary: pip install -e '.[bench]' (eclipse-sumo, traci)")
    pairs = []
    with tempfile.TemporaryDirectory(prefix="vs_sumo-") as d:
        work = Path(d)
        profile = work / "leader_profile.csv"
        trace = b""

        def one(i: int, cpu: int | None) -> dict[str, Any]:
            """SUMO, then ours (and the baseline, first every other run), on ``cpu`` or free."""
            nonlocal trace
            peer_dir = work / f"sumo-{i}-{'free' if cpu is None else cpu}"
            sumo = run_peer(peer, peer_dir, env, cpu)
            if not trace:
                leader_profile(peer_dir / "leader_profile.csv", profile)
                trace = (peer_dir / "leader_profile.csv").read_bytes()
            elif (peer_dir / "leader_profile.csv").read_bytes() != trace:
                raise BenchError("the SUMO peer wrote a different leader trace this run")
            base = None
            if baseline is not None and i % 2 == 1:
                base = run_ours(profile, i, sensors, work, env, baseline, cpu)
            ours = run_ours(profile, i, sensors, work, env, HERE, cpu)
            if baseline is not None and base is None:
                base = run_ours(profile, i, sensors, work, env, baseline, cpu)
            if ours["steps"] != sumo["steps"]:
                raise BenchError(f"step counts differ: ours {ours['steps']}, SUMO {sumo['steps']}")
            pair: dict[str, Any] = {
                "ours": ours,
                "sumo": sumo,
                "speed_ratio": ours["vehicle_steps_per_s"] / sumo["vehicle_steps_per_s"],
            }
            if base is not None:
                pair["baseline"] = base
                pair["baseline_speed_ratio"] = (
                    base["vehicle_steps_per_s"] / sumo["vehicle_steps_per_s"]
                )
                pair["ours_over_baseline"] = (
                    ours["vehicle_steps_per_s"] / base["vehicle_steps_per_s"]
                )
            return pair

        for i in range(runs):
            # Strictly alternating, SUMO, ours, SUMO, ours, ...: the first SUMO run writes the
            # trace that ours replays (the same every run: the peer is deterministic). Each
            # pair runs free (as a user runs either), then both sides pinned to one CPU.
            pair = one(i, None)
            if cpu is not None:
                pinned = one(i, cpu)
                for side in ("ours", "sumo", "baseline"):
                    if side in pair and pinned[side]["l2_ratio"] != pair[side]["l2_ratio"]:
                        raise BenchError(f"{side}: a different run on one CPU")
                pair["one_cpu"] = pinned
            pairs.append(pair)
    ours_l2 = [p["ours"]["l2_ratio"] for p in pairs]
    sumo_l2 = [p["sumo"]["l2_ratio"] for p in pairs]
    l2_spread = max(ours_l2) - min(ours_l2)
    result = {
        "benchmark": "vs_sumo",
        "scenario": {
            "peer": "SUMO 1.28 + TraCI, Plexe Ploeg CACC (PLOEG)",
            "trace": "steps",
            "vehicles": VEHICLES,
            "headway_s": HEADWAY_S,
            "step_s": STEP_S,
            "bsm_hz": BSM_HZ,
            "sensors": sensors,
            "signed_bsms": True,
            "runs": runs,
        },
        "speed_ratio": spread([p["speed_ratio"] for p in pairs]),
        "speed_goal_met": statistics.median(p["speed_ratio"] for p in pairs) >= 2.0,
        "one_cpu": None
        if cpu is None
        else {
            "cpu": cpu,
            "speed_ratio": spread([p["one_cpu"]["speed_ratio"] for p in pairs]),
            "vehicle_steps_per_s": {
                "ours": spread([p["one_cpu"]["ours"]["vehicle_steps_per_s"] for p in pairs]),
                "sumo": spread([p["one_cpu"]["sumo"]["vehicle_steps_per_s"] for p in pairs]),
            },
            "ours_over_baseline": None
            if baseline is None
            else spread([p["one_cpu"]["ours_over_baseline"] for p in pairs]),
        },
        "vehicle_steps_per_s": {
            "ours": spread([p["ours"]["vehicle_steps_per_s"] for p in pairs]),
            "sumo": spread([p["sumo"]["vehicle_steps_per_s"] for p in pairs]),
        },
        "l2_ratio": {
            "ours": spread(ours_l2),
            "sumo_plexe_ploeg": spread(sumo_l2),
            "ours_over_sumo": statistics.median(ours_l2) / statistics.median(sumo_l2),
        },
        # The goal: below the peer by more than our run-to-run spread (every run below it).
        "l2_goal_met": statistics.median(sumo_l2) - max(ours_l2) > l2_spread,
        "max_abs_spacing_error_m": {
            "ours": spread([p["ours"]["max_abs_spacing_error_m"] for p in pairs]),
            "sumo_plexe_ploeg": spread([p["sumo"]["max_abs_spacing_error_m"] for p in pairs]),
        },
        "pairs": pairs,
    }
    if baseline is not None:
        result["baseline"] = {
            "tree": str(baseline),
            "speed_ratio": spread([p["baseline_speed_ratio"] for p in pairs]),
            "ours_over_baseline": spread([p["ours_over_baseline"] for p in pairs]),
            "l2_ratio": spread([p["baseline"]["l2_ratio"] for p in pairs]),
        }
    return result


def main(argv: Sequence[str] | None = None) -> int:
    ap = Parser(prog="vs_sumo.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="interleaved pairs (default 5)")
    ap.add_argument("--sensors", choices=["noisy", "can", "ideal"], default="noisy")
    ap.add_argument("--peer", type=Path, default=DEFAULT_PEER, help="sumo_platoon.py")
    ap.add_argument(
        "--baseline",
        type=Path,
        metavar="DIR",
        help="also run another checkout's simulator in every pair (old against new, same runs)",
    )
    ap.add_argument(
        "--cpu",
        type=int,
        default=max(os.sched_getaffinity(0)),
        help="the CPU of each pair's pinned runs (default: the highest this process may use)",
    )
    ap.add_argument("--free-only", action="store_true", help="no pinned runs")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    if args.cpu not in os.sched_getaffinity(0):
        ap.error(f"--cpu {args.cpu}: not one of this process's CPUs")
    cpu = None if args.free_only else args.cpu
    try:
        result = compare(args.runs, args.sensors, args.peer, args.baseline, cpu)
    except BenchError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
