"""platoon-experiment falsify, run as a user runs it: a real local Dask cluster of worker
processes, a scheduler and two workers started as their own processes, real files, and the
replay of the worst case through platoon-sim's own options and the in-process backend."""

from __future__ import annotations

import csv
import io
import json
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from platoon.experiments import main as experiment
from platoon.experiments.falsify import (
    ACCEL_MPS2,
    JERK_UP_MPS3,
    LEAD_IN_S,
    SETTLE_S,
    SPEED_MAX_MPS,
    Space,
    leader_csv,
    leader_motion,
    population_plan,
)
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import KillFault, RadarDropout, parse_fault
from platoon.sim.main import build_sim_config, sim_parser
from platoon.sim.outputs.metrics import summarize
from platoon.sim.scene.profiles import read_speed_profile

# The floor off at h = 0.2 s on 4 cars: a hard stop with the radio out, or a car whose agent
# died while the one ahead brakes, collides; the search has to find one in a small budget.
COLLIDING = ["--vehicles", "4", "--headway", "0.2", "--no-headway-floor"]
BUDGET = 48  # seeds 0-4 find a collision at evaluations 7, 29, 13, 1, 8


def falsify(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "platoon.experiments.main", "falsify", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def exit_status(argv: list[str]) -> int:
    """``platoon-experiment`` in this process (argparse's usage errors exit)."""
    try:
        return experiment.main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@pytest.fixture(scope="module")
def found(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The small search with the floor off, on a local cluster of two worker processes."""
    out = tmp_path_factory.mktemp("falsify")
    p = falsify(*COLLIDING, "--budget", str(BUDGET), "--workers", "2", "--json", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "on 2 local worker processes" in p.stderr
    return out, json.loads(p.stdout)


def test_with_the_floor_off_at_h_0_2_s_it_finds_a_collision(
    found: tuple[Path, dict[str, Any]],
) -> None:
    out, summary = found
    worst = summary["worst"]
    assert worst["min_gap_m"] < 0.0 and worst["collision"]
    assert worst["headway_s"] == 0.2  # --headway fixes it: not searched
    assert "headway_s" not in worst["parameters"]
    assert summary["evaluations"] == summary["budget"] == BUDGET
    table = rows(out / "evaluations.csv")
    assert [int(r["evaluation"]) for r in table] == list(range(1, BUDGET + 1))
    gaps = [float(r["min_gap_m"]) for r in table]
    # The summary's worst is the table's smallest, and its first collision the table's first.
    assert min(gaps) == worst["min_gap_m"] and gaps.index(min(gaps)) + 1 == worst["evaluation"]
    first = next(i for i, g in enumerate(gaps, start=1) if g <= 0.0)
    assert summary["first_collision_evaluation"] == first
    assert {int(r["generation"]) for r in table} == set(range(summary["generations"]))
    png = (out / "search.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_the_worst_case_replays_exactly_from_its_command_line(
    found: tuple[Path, dict[str, Any]],
) -> None:
    out, summary = found
    record = json.loads((out / "worst.json").read_text())
    argv = shlex.split(record["command"])
    assert argv == record["argv"] and argv[0] == "platoon-sim"
    config = build_sim_config(sim_parser().parse_args(argv[1:]))
    assert config.leader_profile == str((out / "worst_leader.csv").resolve())
    assert config.control.upper.headway_s == 0.2 and not config.control.upper.headway_floor
    assert config.faults == record["faults"] and config.seed == record["seed"]
    replay = summarize(run_inproc(config))
    assert replay.min_gap_m == record["min_gap_m"] == summary["worst"]["min_gap_m"]  # bitwise
    assert replay.collision and record["replay"]["reproduced"]
    profile = read_speed_profile(out / "worst_leader.csv")
    assert profile.warning() is None  # nothing to repair: the samples as rendered


def test_the_budget_is_a_hard_cap_on_a_scheduler_and_two_workers(
    dask_cluster: str, tmp_path: Path
) -> None:
    # 7 = a population of 5 and a second generation cut short after 2 trials; the other
    # objective, on a cheap platoon.
    p = falsify(
        "--vehicles", "2", "--segments", "1", "--budget", "7", "--objective", "min_ttc_s",
        "--scheduler", dask_cluster, "--json", "--out", str(tmp_path),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert f"on the Dask cluster at {dask_cluster}" in p.stderr
    summary = json.loads(p.stdout)
    assert (summary["evaluations"], summary["population"], summary["generations"]) == (7, 5, 2)
    table = rows(tmp_path / "evaluations.csv")
    assert len(table) == 7
    assert [int(r["generation"]) for r in table] == [0] * 5 + [1] * 2
    ttc = [float(r["min_ttc_s"]) for r in table]  # inf: nobody closed in
    assert summary["worst"]["min_ttc_s"] == min(ttc)
    assert json.loads((tmp_path / "worst.json").read_text())["replay"]["reproduced"]


@pytest.mark.parametrize("budget", [5, 7, 23, 36, 48, 200, 2000, 2003])
@pytest.mark.parametrize("parameters", [5, 15])
def test_the_population_fits_the_budget(budget: int, parameters: int) -> None:
    size, generations = population_plan(budget, parameters)
    assert 5 <= size <= max(5, 10 * parameters)
    assert size * (generations - 1) < budget <= size * generations  # the last one cut short
    if budget >= 20:
        assert generations >= 4
    if budget in (36, 48, 200, 2000):  # a size near the rule's divides them
        assert size * generations == budget


def test_the_default_box_at_2000_evaluations_makes_16_generations_of_125() -> None:
    assert len(Space(vehicles=8).dims) == 16
    assert population_plan(2000, 16) == (125, 16)  # 10 x 16 = 160 would cut the 13th in half


def _random_cases(space: Space, n: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = [rng.integers(d.lo, d.hi + 1) if d.integer else rng.uniform(d.lo, d.hi)
             for d in space.dims]  # fmt: skip
        out.append(space.case(x))
    return out


def test_the_leader_keeps_its_limits(tmp_path: Path) -> None:
    space = Space(vehicles=8)
    dt = space.dt_s
    for case in _random_cases(space, 300, seed=1):
        t, v, a = leader_motion(case, dt)
        assert t[-1] == pytest.approx(LEAD_IN_S + sum(d for d, _ in case.segments) + SETTLE_S)
        assert np.all(v >= 0.0) and np.all(v <= SPEED_MAX_MPS)
        assert np.all(a >= ACCEL_MPS2[0]) and np.all(a <= ACCEL_MPS2[1])
        # Only a stop or the speed limit ends a braking or a push at once (within a step).
        ends = (v[1:] == 0.0) | (v[1:] == SPEED_MAX_MPS)
        held = np.diff(v)[~ends] - a[1:][~ends] * dt  # the acceleration held over a step
        assert np.max(np.abs(held)) < 1e-12
        # Braking builds up at most at the case's jerk, pushing at JERK_UP.
        jerk = np.diff(a) / dt
        assert np.all(jerk[~ends] >= -case.brake_jerk_mps3 - 1e-9)
        assert np.all(jerk[~ends] <= JERK_UP_MPS3 + 1e-9)
    # The rendered trace is what platoon-sim reads back (to the CSV's micrometre per second).
    case = _random_cases(space, 1, seed=2)[0]
    path = tmp_path / "leader.csv"
    path.write_text(leader_csv(case, dt))
    profile = read_speed_profile(path)
    t, v, _ = leader_motion(case, dt)
    assert np.array_equal(profile.t_s, t)
    assert np.max(np.abs(profile.v_mps - v)) <= 5e-7


def test_a_vector_becomes_the_run_it_names() -> None:
    space = Space(vehicles=6, headway_floor=False)
    names = [d.name for d in space.dims]
    assert names[:4] == ["v0_mps", "brake_jerk_mps3", "seg1_s", "seg1_accel_mps2"]
    assert {"fault", "fault_at", "fault_len_s", "fault_vehicle", "headway_s", "seed"} <= set(names)
    kinds = set()
    for case in _random_cases(space, 200, seed=3):
        active_s = LEAD_IN_S + sum(d for d, _ in case.segments)
        for spec in case.faults:
            fault = parse_fault(spec, space.vehicles)
            kinds.add(type(fault).__name__)
            if isinstance(fault, KillFault):
                t0, t1 = fault.t_s, None
            elif isinstance(fault, RadarDropout):
                t0, t1 = fault.t0_s, fault.t1_s
                assert fault.vehicle >= 1  # a follower's radar
            else:
                t0, t1 = fault
            assert 0.0 <= t0 <= active_s  # within the leader's active part
            assert round(t0 * 100) == pytest.approx(t0 * 100)  # on the control step
            if t1 is not None:
                assert 0.5 - 0.011 <= t1 - t0 <= 20.0 + 0.011
        assert 0.2 <= case.headway_s <= 1.0 and round(case.headway_s, 3) == case.headway_s
        assert 0 <= case.seed <= 9999 and isinstance(case.seed, int)
        config = build_sim_config(sim_parser().parse_args(space.sim_args(case, "leader.csv")))
        assert config.control.upper.headway_s == case.headway_s
        assert config.seed == case.seed and config.faults == list(case.faults)
        assert not config.control.upper.headway_floor and config.backend == "inproc"
    assert kinds == {"KillFault", "RadarDropout", "tuple"}  # every fault, and runs without one
    assert any(not c.faults for c in _random_cases(space, 50, seed=4))
    # Fixed by the command line: not searched.
    fixed = Space(vehicles=6, headway_s=0.5, run_seed=7, fault_kinds=("none",))
    assert not {"headway_s", "seed", "fault", "fault_at"} & {d.name for d in fixed.dims}
    case = _random_cases(fixed, 1, seed=5)[0]
    assert (case.headway_s, case.seed, case.faults) == (0.5, 7, ())


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--budget", "4"], "--budget"),
        (["--vehicles", "1"], "--vehicles"),
        (["--headway", "0"], "--headway"),
        (["--headway", "nan"], "--headway"),
        (["--segments", "0"], "--segments"),
        (["--faults", "lidar-dropout"], "lidar-dropout"),
        (["--faults", "none,none"], "twice"),
        (["--workers", "0"], "--workers"),
        (["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
        (["--objective", "jerk"], "--objective"),
        (["--run-seed", "-1"], "--run-seed"),
    ],
)
def test_bad_input_exits_2_with_one_line_before_anything_runs(
    args: list[str],
    named: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    restore_signals: None,
) -> None:
    out = tmp_path / "out"
    assert exit_status(["falsify", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and named in err, err
    assert not out.exists()  # found before the folder is made


def test_bad_input_from_the_command_line_exits_2(tmp_path: Path) -> None:
    p = falsify("--budget", "3", "--out", str(tmp_path / "out"))
    assert p.returncode == 2
    assert len(p.stderr.splitlines()) == 1 and "--budget" in p.stderr
    assert not (tmp_path / "out").exists()
