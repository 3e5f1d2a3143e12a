"""Every way out of ``platoon-agent`` but the end of a run says why, in one line, and is
non-zero: a user starting agents by hand on several hosts sees what happened."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
import zenoh

from platoon.agent import can_io
from platoon.agent.core import AgentConfig
from platoon.agent.main import EXIT_BUS_FAILED, EXIT_GAVE_UP
from platoon.agent.protocol import (
    READY_TICK,
    REPORT_DECODER,
    AgentRunConfig,
    config_key,
)
from platoon.agent.runconfig import nonce_of, sign_run_config
from platoon.config import V2VParams, to_toml
from platoon.histogram import BINS
from platoon.sim.backends.can_transport import can_key, encode_batch, world_key
from platoon.v2v.link import member_key
from platoon.v2v.pki import make_platoon_pki, write_pki
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session

PKI = make_platoon_pki("p1", [0, 1, 2])


@pytest.fixture
def net(tmp_path: Path) -> Iterator[tuple[str, zenoh.Session, Path]]:
    """A Zenoh peer listening on a free loopback port (the world's side), and the keys."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    certs = tmp_path / "certs"
    write_pki(certs, PKI)
    with open_session(ZenohOptions(listen=[endpoint])) as s:
        q = serve(s)
        yield endpoint, s, certs
        q.undeclare()  # type: ignore[no-untyped-call]


def start_agent(
    vid: int, endpoint: str, certs: Path, tmp_path: Path, *extra: str, lockstep: bool = True
) -> subprocess.Popen[str]:
    """Agent ``vid`` on the simulator's bus. Lockstep, as a simulator asks for it: its signed
    run configuration (``serve``); otherwise a car's own configuration (``--config``)."""
    argv = [sys.executable, "-m", "platoon.agent.main", "--id", str(vid), "--certs", str(certs),
            "--zenoh-connect", endpoint, "--can", f"platoon-sim:p1/{vid}", *extra]  # fmt: skip
    if not lockstep:
        path = tmp_path / f"veh-{vid}.toml"
        path.write_bytes(to_toml(AgentRunConfig(agent=agent_cfg(vid), run_id="r1")))
        argv += ["--config", str(path)]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def agent_cfg(vid: int) -> AgentConfig:
    return AgentConfig(vehicle_id=vid, predecessor=vid - 1 if vid else None)


def serve(session: zenoh.Session) -> zenoh.Queryable[None]:
    """The world's side of joining: each vehicle's lockstep run configuration, signed."""

    def on_query(q: zenoh.Query) -> None:
        nonce = nonce_of(str(q.parameters))
        vid = int(str(q.key_expr).rsplit("/", 1)[1])
        if nonce is not None:
            run = AgentRunConfig(agent=agent_cfg(vid), run_id="r1", lockstep=True)
            q.reply(q.key_expr, sign_run_config(run, PKI.simulator, nonce))

    return session.declare_queryable(config_key("p1", "*"), on_query)


def finish(p: subprocess.Popen[str], timeout: float = 30.0) -> tuple[int, list[str]]:
    try:
        _, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, err.strip().splitlines()


def wait_member(s: zenoh.Session, vid: int, timeout_s: float = 20.0) -> None:
    """Until vehicle vid's agent is on the network (its liveliness token)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(s.liveliness().get(member_key("p1", vid), timeout=1.0)):
            return
        time.sleep(0.05)
    raise AssertionError(f"agent {vid} never appeared")


def clock(session: zenoh.Session, vid: int, tick: int) -> None:
    frame = can_io.Codec().encode(can_io.SIM_CLOCK, {"TICK": tick, "TIME_MS": 0})
    session.put(can_key("p1", vid, "rx"), encode_batch(0.0, [(can_io.SIM_CLOCK, frame)]))


def test_no_predecessor_gives_up_saying_so(net, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    endpoint, _, certs = net
    p = start_agent(2, endpoint, certs, tmp_path, "--predecessor-timeout", "1")
    code, lines = finish(p)
    assert code == EXIT_GAVE_UP and len(lines) == 1, lines
    assert "predecessor (vehicle 1) did not appear" in lines[0] and "1 s" in lines[0]


@pytest.mark.realtime
def test_a_run_that_ended_before_the_agent_joined(net, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    endpoint, s, certs = net
    p = start_agent(0, endpoint, certs, tmp_path)
    wait_member(s, 0)
    time.sleep(0.3)  # its bus subscribes after its radio's token
    clock(s, 0, READY_TICK)  # the first frame it hears is the stop frame
    code, lines = finish(p)
    assert code == EXIT_GAVE_UP and lines == [
        "platoon-agent: the run had ended before this agent joined it"
    ]


@pytest.mark.realtime
def test_the_simulator_vanishing_is_said(net, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    endpoint, s, certs = net
    token = s.liveliness().declare_token(world_key("p1"))
    p = start_agent(0, endpoint, certs, tmp_path)
    wait_member(s, 0)
    time.sleep(0.5)
    token.undeclare()  # type: ignore[no-untyped-call]
    code, lines = finish(p)
    assert code == EXIT_BUS_FAILED and lines == [
        "platoon-agent: the CAN bus failed (the simulator is gone); stopping"
    ]


@pytest.mark.realtime
@pytest.mark.parametrize(("sig", "running"), [("SIGTERM", False), ("SIGINT", True)])
def test_a_signal_is_said_with_its_name(net, tmp_path: Path, sig: str, running: bool) -> None:  # type: ignore[no-untyped-def]
    """Before the run (waiting for the predecessor) or in it (after the first tick)."""
    endpoint, s, certs = net
    vid = 0 if running else 1
    p = start_agent(vid, endpoint, certs, tmp_path)
    wait_member(s, vid)
    time.sleep(0.3)
    if running:
        clock(s, 0, 0)
        time.sleep(0.5)
    p.send_signal(getattr(signal, sig))
    code, lines = finish(p)
    signum = getattr(signal, sig).value
    assert code == 128 + signum and len(lines) == 1, lines
    assert f"stopped by {sig}" in lines[0]
    assert ("at t = 0.00 s" if running else "before the run began") in lines[0]


def test_real_time_loop_jitter_is_a_bounded_histogram(net, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A real-time loop's jitter is kept as a histogram, not a sample per cycle: the report
    counts every cycle that slept (the others overran), in at most BINS bins, and its
    p99 is the histogram's. The loop starts on the car's own sensors and ends on a signal."""
    endpoint, s, certs = net
    report = tmp_path / "report.json"
    p = start_agent(0, endpoint, certs, tmp_path, "--report", str(report), lockstep=False)
    wait_member(s, 0)
    time.sleep(0.3)
    codec = can_io.Codec()
    speed = codec.encode(can_io.STEERING_REPORT, {"SPEED": 90.0})
    accel = codec.encode(can_io.ACCEL, {"ACCEL_X": 0.0})
    end = time.monotonic() + 1.5
    while time.monotonic() < end:  # the car's sensors, at 100 Hz
        frames = [(can_io.STEERING_REPORT, speed), (can_io.ACCEL, accel)]
        s.put(can_key("p1", 0, "rx"), encode_batch(time.time(), frames))
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    code, lines = finish(p)
    assert code == 128 + signal.SIGTERM and len(lines) == 1, lines
    r = REPORT_DECODER.decode(report.read_bytes())
    j = r.loop_jitter_ms
    assert r.cycles >= 50 and j.n + r.deadline_misses == r.cycles
    assert sum(j.counts.values()) == j.n and 0 < len(j.counts) <= BINS
    assert r.loop_jitter_ms_p99 == j.percentile(99) and j.max_ms is not None
    assert 0.0 < r.loop_jitter_ms_p99 <= j.max_ms


@pytest.mark.parametrize(
    ("run", "named"),
    [
        (AgentRunConfig(agent=agent_cfg(1), lockstep=True), "lockstep = true"),
        (AgentRunConfig(agent=msgspec.structs.replace(agent_cfg(1), formed_start=True)),
         "formed_start = true"),
        (AgentRunConfig(agent=msgspec.structs.replace(agent_cfg(1), estimation="raw")),
         'estimation = "raw"'),
        (AgentRunConfig(agent=msgspec.structs.replace(agent_cfg(1), temp_id_seed=3)),
         "temp_id_seed"),
        (AgentRunConfig(agent=agent_cfg(1), v2v=V2VParams(latency_ms=100.0)), "latency_ms"),
        (AgentRunConfig(agent=agent_cfg(1), v2v=V2VParams(loss=0.1)), "loss"),
    ],
)  # fmt: skip
def test_a_cars_configuration_may_not_say_what_only_a_simulator_can(
    tmp_path: Path, run: AgentRunConfig, named: str
) -> None:
    certs = tmp_path / "certs"
    write_pki(certs, PKI)
    path = tmp_path / "car.toml"
    path.write_bytes(to_toml(run))
    p = subprocess.run(
        [sys.executable, "-m", "platoon.agent.main", "--id", "1", "--certs", str(certs),
         "--config", str(path), "--can", "virtual:car"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert str(path) in lines[0] and named in lines[0], lines


@pytest.mark.parametrize(
    ("extra", "env", "said"),
    [
        ([], {}, "no CAN bus: give --can INTERFACE:CHANNEL"),
        (["--can", "virtual:car", "--bus-kwargs", "port"], {}, "--bus-kwargs 'port': expected"),
        (["--can", "socketcand:can0", "--bus-kwargs", "host=127.0.0.1", "port=1"], {},
         "--can socketcand:can0: cannot open the bus"),
        ([], {"CAN_INTERFACE": "nosuchbus", "CAN_CHANNEL": "x"},
         "python-can's configuration: Unknown interface type \"nosuchbus\""),
    ],
)  # fmt: skip
def test_a_bus_that_cannot_be_had_is_said_in_one_line(
    tmp_path: Path, extra: list[str], env: dict[str, str], said: str
) -> None:
    certs = tmp_path / "certs"
    write_pki(certs, PKI)
    path = tmp_path / "car.toml"
    path.write_bytes(to_toml(AgentRunConfig(agent=agent_cfg(1))))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    p = subprocess.run(
        [sys.executable, "-m", "platoon.agent.main", "--id", "1", "--certs", str(certs),
         "--config", str(path), "--zenoh-listen", endpoint, *extra],
        capture_output=True, text=True, timeout=60,
        env={**os.environ, **env, "HOME": str(tmp_path)},  # (no ~/.canrc)
    )  # fmt: skip
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert said in lines[0], lines
