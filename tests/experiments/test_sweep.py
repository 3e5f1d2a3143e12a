"""platoon-experiment sweep, run as a user runs it: real Dask clusters (a local one, and a
scheduler with two workers started as their own processes on 127.0.0.1), real run folders,
a real SIGKILL."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import pytest

from platoon.config import field_paths, set_fields
from platoon.errors import ConfigError
from platoon.experiments import main as experiment
from platoon.experiments.sweep import (
    RUNS,
    Axis,
    heatmap_grid,
    parse_axis,
    resolve_name,
)
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import OPTION, OPTIONS, SimConfig, load_config
from platoon.sim.main import build_sim_config, sim_parser
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import summary_json
from platoon.sim.outputs.run_mcap import RECORDING, read_recording, state_topic
from tests.conftest import stderr_on_a_terminal
from tests.sim.test_config import SAMPLE

# 2 x 2 runs, 3 vehicles, 6 s of the sinusoid (its oscillation starts at 5 s): short runs.
BASE = ["--scenario", "sinusoid", "--vehicles", "3", "--duration", "6"]
SETS = ["--set", "headway=0.4,0.8", "--set", "loss=0,0.3"]
HEADWAYS, LOSSES = (0.4, 0.8), (0.0, 0.3)
RUN_NAMES = {f"control.upper.headway_s={h}__v2v.loss={p}" for h in HEADWAYS for p in LOSSES}


def sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "platoon.experiments.main", "sweep", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def rows(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))


def ran(stderr: str) -> set[str]:
    """The runs a sweep says it ran (one line each off a terminal)."""
    return {line.split()[2] for line in stderr.splitlines() if line.startswith("sweep: ran ")}


def on_a_terminal(*args: str) -> tuple[int, str, str]:
    """A sweep with its stderr on a pseudo-terminal (stdout a pipe)."""
    return stderr_on_a_terminal(
        [sys.executable, "-m", "platoon.experiments.main", "sweep", *args], 300
    )


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The 2 x 2 sweep on a local cluster of two worker processes, its stderr a terminal."""
    out = tmp_path_factory.mktemp("local")
    code, _, err = on_a_terminal(*BASE, *SETS, "--workers", "2", "--out", str(out))
    assert code == 0, err
    return out, err


@pytest.fixture(scope="module")
def local_out(local: tuple[Path, str]) -> Path:
    return local[0]


def test_a_sweep_shows_its_progress_on_a_terminal(local: tuple[Path, str]) -> None:
    _, err = local
    assert "on 2 local worker processes" in err
    assert "sweep: 100%" in err and "4/4" in err  # the bar, at its end
    assert ran(err) == set()  # the bar, not a line per run


def test_a_sweep_on_a_local_cluster(local_out: Path) -> None:
    table = rows(local_out)
    # One row per combination, sorted by the swept values; the parameters as given.
    assert [(float(r["headway"]), float(r["loss"])) for r in table] == [
        (h, p) for h in HEADWAYS for p in LOSSES
    ]
    assert {r["run"] for r in table} == RUN_NAMES
    for r in table:
        folder = local_out / RUNS / r["run"]
        # Each run ran its own combination: the configuration it held and what it did.
        config = load_config(folder / "config.toml")
        assert config.control.upper.headway_s == float(r["headway"])
        assert config.v2v.loss == float(r["loss"])
        assert (config.scenario, config.vehicles, config.duration_s) == ("sinusoid", 3, 6.0)
        assert config.backend == "inproc"
        summary = json.loads((folder / "summary.json").read_text())
        assert (folder / "timeseries.csv.gz").stat().st_size > 0
        # Streamed as platoon-sim --out streams it: the recording too, a state a step.
        states = Counter(m.topic for m in read_recording(folder / RECORDING, [state_topic(2)]))
        assert states[state_topic(2)] == round(6.0 / 0.01) + 1
        assert not (folder / "platoon.png").exists()  # figures only with --figures
        # The summary's figures flattened as documented.
        assert float(r["min_gap_m"]) == summary["min_gap_m"]
        assert float(r["amplification_l2_accel_max"]) == max(summary["amplification_l2_accel"])
        assert float(r["followers.max_abs_spacing_error_m_max"]) == max(
            f["max_abs_spacing_error_m"] for f in summary["followers"]
        )
        assert float(r["v2v.loss_ratio"]) == summary["v2v"]["loss_ratio"]
        assert int(r["events"]) == len(summary["events"])
        assert "timing.wall_s" not in r  # the wall clock is not a result
        # The radio lost what it was set to lose (0.3 over 100 BSMs a follower).
        assert (float(r["v2v.loss_ratio"]) > 0.1) == (float(r["loss"]) > 0.0)
    # A wider headway keeps a wider gap at the same speeds: the 0.4 s runs hold the
    # single-fault floor, 0.525 s (platoon.agent.safety), from the start (0.275 s x 27.8 m/s
    # ~ 7.6 m less).
    gap = {(float(r["headway"]), float(r["loss"])): float(r["min_gap_m"]) for r in table}
    assert all(gap[0.8, p] - gap[0.4, p] > 6.5 for p in LOSSES)
    png = (local_out / "heatmap.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_a_sweep_run_is_the_simulator_run_of_its_combination(local_out: Path) -> None:
    """The worker's run and platoon-sim's in-process run of the same configuration agree."""
    ns = sim_parser().parse_args(
        [*BASE, "--backend", "inproc", "--headway", "0.8", "--loss", "0.3"]
    )
    mine = summarize(run_inproc(build_sim_config(ns)))
    theirs = json.loads(
        (
            local_out / RUNS / "control.upper.headway_s=0.8__v2v.loss=0.3" / "summary.json"
        ).read_text()
    )
    mine_json = json.loads(summary_json(mine))
    mine_json.pop("timing")
    theirs.pop("timing")
    assert mine_json == theirs


def test_the_same_sweep_on_a_scheduler_and_two_workers_gives_the_same_csv(
    local_out: Path, dask_cluster: str, tmp_path: Path
) -> None:
    # The values in another order: the rows are still sorted, the bytes the same.
    p = sweep(
        *BASE, "--set", "headway=0.8,0.4", "--set", "loss=0.3,0", "--scheduler", dask_cluster,
        "--out", str(tmp_path),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert f"on the Dask cluster at {dask_cluster}" in p.stderr
    assert ran(p.stderr) == RUN_NAMES
    assert (tmp_path / "sweep.csv").read_bytes() == (local_out / "sweep.csv").read_bytes()


def _summaries(out: Path) -> dict[str, tuple[int, int]]:
    """The finished runs: run name -> (inode, mtime) of its summary.json."""
    found = {}
    for f in (out / RUNS).glob("*/summary.json"):
        st = f.stat()
        found[f.parent.name] = (st.st_ino, st.st_mtime_ns)
    return found


def test_a_killed_sweep_runs_only_what_is_missing(
    local_out: Path, dask_cluster: str, tmp_path: Path
) -> None:
    cmd = [sys.executable, "-m", "platoon.experiments.main", "sweep", *BASE, *SETS]
    # One worker, so that the runs finish one by one and the kill comes between two.
    p = subprocess.Popen(
        [*cmd, "--workers", "1", "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        while not _summaries(tmp_path) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.02)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        # Its workers go with it (the local cluster's processes watch their parent).
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                os.killpg(p.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail("the killed sweep's worker processes are still running")
    finally:
        with contextlib.suppress(ProcessLookupError):  # whatever is left of it
            os.killpg(p.pid, signal.SIGKILL)
    before = _summaries(tmp_path)
    assert 1 <= len(before) < len(RUN_NAMES)
    # Run again (on the scheduler's workers, already started: the test's time).
    again = sweep(*BASE, *SETS, "--scheduler", dask_cluster, "--out", str(tmp_path))
    assert again.returncode == 0, again.stderr
    # Only the missing runs ran; the finished ones were kept as they were.
    assert ran(again.stderr) == RUN_NAMES - set(before)
    assert f"({len(RUN_NAMES) - len(before)} ran, {len(before)} kept)" in again.stdout
    after = _summaries(tmp_path)
    assert set(after) == RUN_NAMES
    assert all(after[name] == before[name] for name in before)
    assert (tmp_path / "sweep.csv").read_bytes() == (local_out / "sweep.csv").read_bytes()
    # A third time there is nothing left to run.
    third = sweep(*BASE, *SETS, "--out", str(tmp_path))
    assert third.returncode == 0, third.stderr
    assert ran(third.stderr) == set() and "(0 ran, 4 kept)" in third.stdout


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--set", "wheelbase_m=1,2"], "wheelbase_m"),  # no such field
        (["--set", "loss=0.1,2"], "loss=2"),  # out of range (V2VParams: loss <= 1)
        (["--set", "headway=abc"], "headway=abc"),
        (["--set", "headway=0"], "headway=0"),  # UpperParams: headway_s > 0
        (["--set", "controller=pid"], "controller=pid"),
        (["--set", "mass_kg=1500"], "ambiguous"),  # the plant's and the controller's model
        (["--set", "loss"], "NAME=V1,V2"),
        (["--set", "loss=0.1,,0.2"], "empty value"),
        (["--set", "loss=0.1,0.10"], "twice"),
        (["--set", "headway=0.5", "--set", "control.upper.headway_s=0.6"], "same field"),
        (["--set", "fault=kill-agent:9@1"], "kill-agent"),  # vehicle 9 of 3
        (["--set", "scenario=nowhere"], "nowhere"),
        (["--set", "loss=0.1", "--scenario", "nowhere"], "nowhere"),
        (["--set", "loss=0.1", "--vehicles", "1"], "--vehicles"),
        (["--set", "loss=0.1,0.2", "--axes", "loss,headway"], "--axes"),
        (["--set", "loss=0.1", "--workers", "0"], "--workers"),
        (["--set", "burst-len=0.5"], "--set burst-len=0.5: expected >= 1.0"),
        (["--set", "bsm_hz=1,200"], "--set bsm_hz=200: expected <= 100.0"),
        (["--set", "headway=inf"], "--set headway=inf: not a finite number"),
        (["--set", "vehicles=2,1"], "--set vehicles=1: expected >= 2"),
        (["--set", "loss=0.1", "--duration", "0"], "--duration: expected > 0.0, got 0.0"),
        (["--set", "loss=0.1", "--backend", "cloud"], "--backend: expected one of"),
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
    base = ["--vehicles", "3"] if "--vehicles" not in args else []
    assert experiment.main(["sweep", *base, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and named in err, err
    assert not out.exists()  # found before the sweep's folder is made


def test_a_folder_with_runs_of_another_configuration_is_refused(
    local_out: Path, capsys: pytest.CaptureFixture[str], restore_signals: None
) -> None:
    before = (local_out / "sweep.csv").read_bytes()
    # --duration 7, where the folder's runs are of 6 s
    assert experiment.main(["sweep", *BASE[:-1], "7", *SETS, "--out", str(local_out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "another configuration" in err, err
    assert (local_out / "sweep.csv").read_bytes() == before


def test_bad_set_from_the_command_line_exits_2(tmp_path: Path) -> None:
    p = sweep("--set", "wheelbase_m=1", "--out", str(tmp_path / "out"))
    assert p.returncode == 2
    assert len(p.stderr.splitlines()) == 1 and "wheelbase_m" in p.stderr


@pytest.mark.parametrize("option", [o.name for o in OPTIONS if o.parse is not None])
def test_platoon_sim_option_names_set_what_the_option_sets(option: str) -> None:
    """``--set OPTION=V`` runs the configuration ``platoon-sim --OPTION V`` runs, for every row
    of the table but the flag, named with dashes as platoon-sim's or with underscores."""
    value = SAMPLE[option]
    expected = build_sim_config(sim_parser().parse_args([f"--{option}", value]))
    assert expected != SimConfig()
    for name in {option, option.replace("-", "_")}:
        axis = parse_axis(SimConfig(), f"{name}={value}")
        assert axis.path == OPTION[option].path and len(axis.values) == 1
        assert set_fields(SimConfig(), {axis.path: msgspec.to_builtins(axis.values[0])}) == expected


@pytest.mark.parametrize(
    ("option", "bad"),
    [
        ("headway", "0"),
        ("headway", "nan"),
        ("duration", "-1"),
        ("loss", "1.5"),
        ("burst-len", "0.5"),
        ("bsm-hz", "0"),
        ("vehicles", "1"),
        ("vehicles", "eight"),
        ("lookahead", "0"),
        ("controller", "pid"),
    ],
)
def test_a_bad_value_is_refused_alike_by_platoon_sim_and_the_sweep(
    option: str, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same problem, each command naming it its way: ``--headway: expected > 0.0, got 0.0``
    and ``--set headway=0: expected > 0.0`` (msgspec's constraint); ``argument --headway: not
    a finite number: 'nan'`` and ``--set headway=nan: not a finite number: 'nan'`` (the row's
    conversion)."""
    try:
        build_sim_config(sim_parser().parse_args([f"--{option}", bad]))
    except SystemExit as exc:  # the conversion's: a usage error from argparse
        assert exc.code == 2
        sim = (
            capsys.readouterr()
            .err.strip()
            .removeprefix(f"platoon-sim: error: argument --{option}: ")
        )
    except ConfigError as exc:
        sim = str(exc).removeprefix(f"--{option}: ").rpartition(", got ")[0]
    else:
        raise AssertionError(f"platoon-sim --{option} {bad} ran")
    with pytest.raises(ConfigError) as sweep_exc:
        parse_axis(SimConfig(), f"{option}={bad}")
    assert str(sweep_exc.value) == f"--set {option}={bad}: {sim}"


def test_names_resolve_to_fields() -> None:
    paths = list(field_paths(SimConfig))
    assert resolve_name("v2v.loss", paths) == "v2v.loss"
    assert resolve_name("upper.wk_radps", paths) == "control.upper.wk_radps"
    assert resolve_name("vehicle.mass_kg", paths) == "vehicle.mass_kg"  # exact beats an end
    assert resolve_name("lowlevel.vehicle.mass_kg", paths) == "control.lowlevel.vehicle.mass_kg"
    assert resolve_name("headway", paths) == "control.upper.headway_s"  # the table's row
    assert resolve_name("latency-ms", paths) == resolve_name("latency_ms", paths)
    with pytest.raises(ConfigError, match="headway_floor=true,false"):
        resolve_name("no-headway-floor", paths)  # a flag takes no values: its field does
    axis = parse_axis(SimConfig(), "v2v.blackouts=[[5, 15]],[]")
    assert axis.values == ([(5.0, 15.0)], [])  # in the order of their JSON text
    assert parse_axis(SimConfig(), "fault=v2v-blackout:1-2").values == (["v2v-blackout:1-2"],)
    assert set_fields(SimConfig(), {"v2v.sign": "false"}).v2v.sign is False


def test_the_heat_map_takes_the_worst_case_over_the_other_parameters() -> None:
    x = Axis("headway", "control.upper.headway_s", (0.4, 0.8))
    y = Axis("loss", "v2v.loss", (0.0, 0.3))
    rows: list[dict[str, Any]] = [
        {"run": f"r{i}", "headway": h, "loss": p, "latency_ms": lat, "min_gap_m": g}
        for i, (h, p, lat, g) in enumerate(
            [
                (0.4, 0.0, 0.0, 5.0), (0.4, 0.0, 100.0, 3.0),
                (0.4, 0.3, 0.0, 2.0), (0.4, 0.3, 100.0, 4.0),
                (0.8, 0.0, 0.0, 9.0), (0.8, 0.0, 100.0, None),
                (0.8, 0.3, 0.0, -1.0), (0.8, 0.3, 100.0, math.inf),
            ]
        )
    ]  # fmt: skip
    low = heatmap_grid(rows, x, y, "min_gap_m", worst_low=True)
    assert low.tolist() == [[3.0, 9.0], [2.0, -1.0]]  # rows: loss; columns: headway
    high = heatmap_grid(rows, x, y, "min_gap_m", worst_low=False)
    assert high.tolist() == [[5.0, 9.0], [4.0, math.inf]]
