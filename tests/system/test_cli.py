"""The command lines, run as a user runs them: real processes, real files."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import stderr_on_a_terminal

BIN = Path(sys.executable).parent


def run(cmd: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / cmd), *args], capture_output=True, text=True, timeout=300)


def test_json_summary_has_the_design_keys() -> None:
    p = run("platoon-sim", "--vehicles", "3", "--duration", "20", "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)  # nothing but the JSON on stdout
    for key in (
        "scenario",
        "controller",
        "headway_s",
        "vehicles",
        "backend",
        "seed",
        "sim_s",
        "collision",
        "min_gap_m",
        "min_ttc_s",
        "string_stable",
        "amplification_l2_accel",
        "amplification_peak_spacing_error",
        "followers",
        "v2v",
        "timing",
        "events",
    ):
        assert key in s
    assert s["vehicles"] == 3 and s["backend"] == "process" and s["sim_s"] == pytest.approx(20.0)
    assert len(s["followers"]) == 2 and len(s["amplification_l2_accel"]) == 2
    assert set(s["followers"][0]) == {
        "index",
        "rms_spacing_error_m",
        "max_abs_spacing_error_m",
        "rms_time_gap_error_s",
        "max_abs_accel_mps2",
        "min_gap_m",
        "rms_accel_mps2",
        "rms_jerk_mps3",
    }
    assert set(s["v2v"]) >= {
        "sent",
        "received",
        "lost",
        "loss_ratio",
        "latency_ms_p50",
        "latency_ms_p99",
        "rejected",
    }
    assert set(s["timing"]) >= {
        "wall_s",
        "realtime_factor",
        "vehicle_steps_per_s",
        "deadline_miss_ratio",
        "loop_jitter_ms_p99",
    }


def test_braking_summary_says_when_the_leader_brakes(tmp_path: Path) -> None:
    """The summary's scenario_events give the time the leader's recorded deceleration starts."""
    p = run(
        "platoon-sim", "--scenario", "braking", "--vehicles", "2", "--backend", "inproc",
        "--duration", "12", "--json", "--out", str(tmp_path),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    from platoon.sim.outputs.artifacts import read_timeseries

    ts = read_timeseries(tmp_path / "timeseries.csv.gz")
    first = ts["t_s"][np.nonzero(ts["a_mps2"][:, 0] < -1.0)[0][0]]
    t_brake = json.loads(p.stdout)["scenario_events"]["braking_start_s"]
    assert first == pytest.approx(t_brake, abs=0.011)


def test_run_folder_and_overlay(tmp_path: Path) -> None:
    for c, backend in (("acc", "inproc"), ("cacc", "process")):
        p = run(
            "platoon-sim", "--vehicles", "3", "--controller", c, "--duration", "30",
            "--backend", backend, "--out", str(tmp_path / c),
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert "collision: False" in p.stdout
        names = {f.name for f in (tmp_path / c).iterdir()}
        run_files = {"summary.json", "config.toml", "timeseries.csv.gz", "run.mcap", "platoon.png"}
        assert names == (run_files | {"agents"} if backend == "process" else run_files)
    agents = {f.name for f in (tmp_path / "cacc" / "agents").iterdir()}
    assert {"agent-1.toml", "agent-1.log", "agent-1.json", "certs"} <= agents
    import tomllib

    cfg = tomllib.loads((tmp_path / "cacc" / "config.toml").read_text())
    assert cfg["vehicles"] == 3 and cfg["control"]["upper"]["controller"] == "cacc"
    # The resolved config runs again as --config and gives the same result (in-process: the
    # lockstep traces of the two backends are the same).
    p = run(
        "platoon-sim", "--config", str(tmp_path / "cacc" / "config.toml"), "--backend", "inproc",
        "--json",
    )  # fmt: skip
    first = json.loads((tmp_path / "cacc" / "summary.json").read_text())
    again = json.loads(p.stdout)
    assert again["followers"] == first["followers"]
    from platoon.sim.outputs.artifacts import read_timeseries

    ts = read_timeseries(tmp_path / "cacc" / "timeseries.csv.gz")
    assert ts["v_mps"].shape == (3001, 3)
    out = tmp_path / "cmp.png"
    p = run("platoon-compare", str(tmp_path / "acc"), str(tmp_path / "cacc"), "-o", str(out))
    assert p.returncode == 0, p.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


BAD_CSV = {
    "missing": None,
    "empty": "",
    "non-numeric": "time_s,speed_mps\n0,1\n1,fast\n",
    "time-reversed": "time_s,speed_mps\n0,1\n2,1\n1,1\n",
    "negative-speed": "time_s,speed_mps\n0,1\n1,-3\n",
    # 10 Hz, 50 empty speed cells: 5.1 s between the valid samples around them (1 s is filled)
    "five-second-hole": "time_s,speed_mps\n"
    + "".join(f"{0.1 * k:.1f},{'' if 40 <= k < 90 else 5.0}\n" for k in range(120)),
}


@pytest.mark.parametrize(
    "args",
    [
        ["--vehicles", "1"],
        ["--vehicles", "0"],
        ["--headway", "0"],
        ["--headway", "-0.5"],
        ["--headway", "nan"],
        ["--scenario", "motorway"],
        ["--loss", "1.5"],
        ["--loss", "-0.1"],
        ["--vehicles", "eight"],
        ["--controller", "pid"],
        ["--bsm-hz", "0"],
        ["--lookahead", "0"],
        ["--lookahead-topology", "ring"],
        ["--leader", "robot"],
        ["--config", "/nonexistent/run.toml"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(args: list[str]) -> None:
    p = run("platoon-sim", *args)
    assert p.returncode == 2
    assert p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr


@pytest.mark.parametrize(
    ("args", "line"),
    [
        # the run configuration's msgspec constraints (platoon.sim.config.OPTIONS)
        (["--headway", "0.0"], "error: --headway: expected > 0.0, got 0.0"),
        (["--loss", "1.5"], "error: --loss: expected <= 1.0, got 1.5"),
        (["--vehicles", "1"], "error: --vehicles: expected >= 2, got 1"),
        (["--burst-len", "0.5"], "error: --burst-len: expected >= 1.0, got 0.5"),
        (["--controller", "pid"], "error: --controller: expected one of acc, cacc, got 'pid'"),
        # the option's conversion of its text
        (
            ["--headway", "inf"],
            "platoon-sim: error: argument --headway: not a finite number: 'inf'",
        ),
        (["--vehicles", "8.0"], "platoon-sim: error: argument --vehicles: not an integer: '8.0'"),
    ],
)
def test_a_bad_value_is_one_line_naming_the_option(args: list[str], line: str) -> None:
    p = run("platoon-sim", "--backend", "inproc", *args)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.splitlines() == [line]


@pytest.mark.parametrize("kind", sorted(BAD_CSV))
def test_bad_leader_profiles_exit_2_with_one_line(tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"{kind}.csv"
    if BAD_CSV[kind] is not None:
        path.write_text(BAD_CSV[kind])
    p = run("platoon-sim", "--leader-profile", str(path))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], p.stderr


def test_a_trace_with_small_holes_runs_with_one_warning(tmp_path: Path) -> None:
    """Empty cells, nan and a repeated time stamp, no gap over 1 s: the run goes on, stderr has
    one line counting the repairs and stdout is still nothing but the JSON summary."""
    rows = [f"{0.1 * k:.1f},{10 + np.sin(0.1 * k):.4f}" for k in range(200)]
    rows[30] = "3.0,"
    rows[31] = "3.1,nan"
    rows[80:84] = ["8.0,", "8.1,", "8.2,NaN", "8.3,"]
    rows.insert(120, rows[119])  # t = 11.9 s twice
    path = tmp_path / "holes.csv"
    path.write_text("time_s,speed_mps\n" + "\n".join(rows) + "\n")
    p = run(
        "platoon-sim", "--backend", "inproc", "--vehicles", "3", "--leader-profile", str(path),
        "--json",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stderr.splitlines() == [
        f"platoon-sim: leader profile {path}: filled 6 missing or invalid samples by "
        "interpolation (longest gap 0.4 s); dropped 1 repeated time stamps (the first kept)"
    ]
    s = json.loads(p.stdout)
    assert s["sim_s"] == pytest.approx(19.9) and not s["collision"]
    assert s["warnings"] == [p.stderr.splitlines()[0].removeprefix("platoon-sim: ")]


def test_bad_config_file_exits_2(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("vehicles = 1\n")
    p = run("platoon-sim", "--config", str(cfg))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    cfg.write_text("wheels = 4\n")
    p = run("platoon-sim", "--config", str(cfg))
    assert p.returncode == 2 and "wheels" in p.stderr


@pytest.mark.parametrize("where", ["under-a-file", "proc"])
def test_out_that_cannot_be_written_exits_2_before_the_run(tmp_path: Path, where: str) -> None:
    """Checked before the run: a 3000 s run (a minute here) would otherwise end in a lost run."""
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "run" if where == "under-a-file" else Path("/proc/platoon-run")
    p = subprocess.run(
        [str(BIN / "platoon-sim"), "--backend", "inproc", "--duration", "3000", "--out", str(out)],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert lines == [f"error: --out {out}: cannot write there ({lines[0].split('(')[-1]}"]


def test_compare_rejects_a_folder_without_a_run(tmp_path: Path) -> None:
    p = run("platoon-compare", str(tmp_path), "-o", str(tmp_path / "x.png"))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


def test_agent_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    good = tmp_path / "agent.toml"
    good.write_text("[agent]\nvehicle_id = 1\npredecessor = 0\n")
    cases = [
        ["--id", "1", "--config", str(tmp_path / "missing.toml"), "--certs", str(tmp_path)],
        ["--id", "2", "--config", str(good), "--certs", str(tmp_path)],  # config is vehicle 1's
        ["--id", "1", "--config", str(good), "--certs", str(tmp_path), "--can", "can0"],
        ["--id", "1", "--config", str(good), "--certs", str(tmp_path)],  # no keys there
        ["--id", "x", "--config", str(good), "--certs", str(tmp_path)],
    ]
    for args in cases:
        p = subprocess.run(
            [sys.executable, "-m", "platoon.agent.main", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr


def _agents_of(run_dir: Path) -> list[int]:
    """Pids of live processes whose command line names this run's folder (its agents)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if str(run_dir) in cmdline and "platoon.agent.main" in cmdline and state != "Z":
            pids.append(int(proc.name))
    return pids


def _reap(p: subprocess.Popen[str], out: Path) -> None:
    """Whatever a failed test left running: the simulator and its agents."""
    import signal

    if p.poll() is None:
        p.kill()
        p.communicate(timeout=30)
    for pid in _agents_of(out):
        os.kill(pid, signal.SIGKILL)


def _start_long_run(out: Path) -> subprocess.Popen[str]:
    """A 3000 s process-backend run of 3 vehicles, returned once it is running: the test
    listens on the world's network for the followers' BSMs, which only a running loop sends
    (a loaded machine may take many seconds to start the agents)."""
    import threading

    import zenoh

    from platoon.v2v.link import bsm_key
    from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    p = subprocess.Popen(
        [str(BIN / "platoon-sim"), "--vehicles", "3", "--duration", "3000", "--out", str(out),
         "--zenoh-listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    heard = threading.Event()
    count = [0]

    def on_bsm(_: object) -> None:
        # Five BSMs (0.4 s simulated, at 10 Hz): the first alone comes at step 0, and a signal
        # then could stop the run before it has a step to keep (sim_s 0, seen on a loaded VM).
        count[0] += 1
        if count[0] >= 5:
            heard.set()

    try:
        with open_session(ZenohOptions(connect=[endpoint])) as s:
            s.declare_subscriber(bsm_key("p1", 2), on_bsm, allowed_origin=zenoh.Locality.REMOTE)
            heard.wait(90)
    except BaseException:
        _reap(p, out)
        raise
    if not heard.is_set() or len(_agents_of(out)) != 3:
        _reap(p, out)
        raise AssertionError(f"the run's three agents are not running: {_agents_of(out)}")
    return p


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGTERM-storm"])
def test_ctrl_c_or_sigterm_keeps_the_run(tmp_path: Path, sig: str) -> None:
    """SIGINT or SIGTERM in the middle of a process-backend run: exit status 130, the run
    folder holds the summary and time series up to the stop, and no agent is left running.
    ``storm``: SIGTERM every 20 ms from then on, while the agents are stopped and the run folder
    is written: it is finished all the same, without a traceback."""
    import signal
    import time

    out = tmp_path / "run"
    p = _start_long_run(out)
    try:
        p.send_signal(getattr(signal, sig.split("-")[0]))
        if sig.endswith("storm"):
            while p.poll() is None:
                time.sleep(0.02)
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGTERM)
        _, stderr = p.communicate(timeout=60)
    finally:
        _reap(p, out)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1].startswith("interrupted")
    assert (out / "platoon.png").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert any(e["kind"] == "interrupted" for e in summary["events"])
    assert 0.0 < summary["sim_s"] < 3000.0
    assert (out / "timeseries.csv.gz").exists() and not summary["collision"]
    assert _agents_of(out) == []


def test_agents_leave_when_the_simulator_is_killed(tmp_path: Path) -> None:
    """SIGKILL of platoon-sim (no stop frame, no clean-up): its agents see the world's
    liveliness token vanish and leave through their safe exit, instead of waiting forever."""
    import signal
    import time

    out = tmp_path / "run"
    p = _start_long_run(out)
    try:
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
        deadline = time.monotonic() + 20
        while _agents_of(out) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _agents_of(out)
    finally:
        _reap(p, out)
    assert left == []
    for i in range(3):
        assert "the simulator is gone" in (out / "agents" / f"agent-{i}.log").read_text()


def _stderr_on_a_terminal(*args: str) -> tuple[int, str, str]:
    """Run platoon-sim with its stderr on a pseudo-terminal (stdout a pipe)."""
    return stderr_on_a_terminal([str(BIN / "platoon-sim"), *args], 120)


@pytest.mark.parametrize("backend", ["inproc", "process"])
def test_a_long_run_shows_progress_on_a_terminal(backend: str) -> None:
    code, out, err = _stderr_on_a_terminal(
        "--vehicles", "3", "--duration", "5", "--backend", backend
    )
    assert code == 0 and "collision: False" in out
    assert "simulated" in err and "x real time" in err and "/5.0 s" in err


def test_no_progress_with_json_or_off_a_terminal() -> None:
    args = ("--vehicles", "3", "--duration", "5", "--backend", "inproc")
    code, out, err = _stderr_on_a_terminal(*args, "--json")
    assert code == 0 and json.loads(out)["sim_s"] == pytest.approx(5.0)
    assert "simulated" not in err  # --json: nothing extra
    p = run("platoon-sim", *args)
    assert p.returncode == 0 and p.stderr == ""  # not a terminal: nothing extra
