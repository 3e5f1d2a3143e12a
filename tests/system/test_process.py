"""The process backend: one agent process per vehicle over real Zenoh on loopback."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh

from platoon.agent.core import AheadVehicle
from platoon.agent.protocol import AgentRunConfig
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.backends.process import agent_argv, run_process
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Summary
from platoon.v2v.link import bsm_key
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session
from platoon.vehicle import FUSION
from tests.conftest import sim_config

TRACE_FIELDS = ("x_m", "v_mps", "a_mps2", "throttle", "brake_mps2", "a_des_mps2", "mode")


def same_traces(a, b) -> bool:  # type: ignore[no-untyped-def]
    return all(np.array_equal(getattr(a.trace, f), getattr(b.trace, f)) for f in TRACE_FIELDS)


def without_timing(s: Summary) -> dict[str, Any]:
    d: dict[str, Any] = msgspec.to_builtins(s)
    d.pop("timing")
    d.pop("backend")
    return d


def test_lockstep_process_equals_inproc_with_latency_and_bursty_loss(tmp_path: Path) -> None:
    """Also the link: at h = 0.3 s the agents widen to their floor (reported on CAN's
    AgentLink in the process backend, handed over in process), and loss bursts take them to
    dCACC and back: the same events, the same headways held."""
    cfg = sim_config(
        vehicles=8, duration_s=20.0, latency_ms=50.0, loss=0.1, burst_len=3.0, headway_s=0.3
    )
    proc = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    assert same_traces(proc, inproc)
    sp, si = summarize(proc), summarize(inproc)
    assert sp.backend == "process" and si.backend == "inproc"
    assert without_timing(sp) == without_timing(si)
    assert sp.v2v.lost > 0 and sp.v2v.latency_ms_p50 == pytest.approx(50.0)
    assert sp.v2v.lockstep_bsm_waits_timed_out == 0
    assert sp.headway_held_max_s > 0.3 and any(e.kind == "headway" for e in sp.events)
    # In lockstep no loop paces itself on the wall clock: no deadline, no jitter sample.
    assert sp.timing.deadline_miss_ratio is None and sp.timing.loop_jitter_ms_p99 is None
    # Every agent left its report and log in the work folder; at the end of a run it leaves
    # without a word (any other way out says why).
    for i in range(8):
        assert (tmp_path / f"agent-{i}.log").read_text() == ""
        report = json.loads((tmp_path / f"agent-{i}.json").read_text())
        assert report["cycles"] == 2001  # 20 s at 100 Hz, both ends
        assert report["deadline_misses"] == 0 and report["loop_jitter_ms"]["n"] == 0


def test_killed_agent_car_is_its_drivers_and_aebs_the_same_in_both_backends(
    tmp_path: Path,
) -> None:
    """SIGKILL of vehicle 3's agent 50 ms before the leader brakes at 8 m/s^2 from 100 km/h
    (6 vehicles, CACC, h = 0.6 s): its kit times out, its driver brakes 1.5 s later, its AEB
    warns, brakes partially and fully; it still hits vehicle 2 (the summary has the impact
    speed). The dead car and those ahead of it move in the process backend as in process, bit
    for bit. (Its follower need not: it learns of the death from the agent's liveliness token,
    at the kill's step in process and when Zenoh brings the token's end in the process
    backend.)"""
    cfg = sim_config(vehicles=6, scenario="braking", headway_s=0.6, faults=["kill-agent:3@9.95"])
    # (Without the wake, which would have the cars ahead feel their followers' push: the
    # follower's part differs between the backends.)
    cfg = msgspec.structs.replace(cfg, wake=False)
    r = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    for f in TRACE_FIELDS:
        assert np.array_equal(getattr(r.trace, f)[:, :4], getattr(inproc.trace, f)[:, :4]), f
    s, si = summarize(r), summarize(inproc)
    # One driver for both backends: the kill, the kit's time-out, the AEB and the collision
    # are the same events, word for word.
    kinds = ("fault", "takeover", "aeb", "collision")
    took = [e for e in s.events if e.kind in kinds]
    assert took == [e for e in si.events if e.kind in kinds]
    assert s.collision and s.collision_speed_mps == si.collision_speed_mps > 0.0
    kill = took[0]
    assert (kill.t_s, kill.vehicle, kill.kind, kill.detail) == (9.95, 3, "fault", "kill-agent 3")
    # Its follower leaves CACC at once: degraded CACC on its radar (the car still drives on,
    # its driver's now), and says why.
    left = next(e for e in s.events if e.kind == "mode" and e.vehicle == 4 and e.t_s >= 9.95)
    assert left.detail == "cacc -> dcacc" and left.reason == "predecessor gone"
    assert 0.0 <= left.t_s - 9.95 <= 0.3
    assert {e.vehicle for e in took} == {3, -1}
    assert [e.kind for e in took] == [
        "fault", "takeover", "takeover", "aeb", "aeb", "aeb", "collision"
    ]  # fmt: skip
    assert took[2].t_s - took[1].t_s == pytest.approx(1.5)
    assert all(e.ttc_s <= t for e, t in zip(took[3:6], (2.6, 1.6, 0.6), strict=True))
    assert r.trace.brake_mps2[-1, 3] == pytest.approx(FUSION.max_brake_decel_mps2)


def test_outside_client_sees_bsms_and_its_injections_change_nothing(tmp_path: Path) -> None:
    """An independent Zenoh client on the run's --zenoh-listen endpoint sees every vehicle's
    BSMs and telemetry; garbage, forged and replayed messages it injects under vehicle 2's key
    are counted as rejected, and the lockstep run ends exactly as without them."""
    cfg = sim_config(vehicles=4, duration_s=15.0)
    clean = run_process(cfg, workdir=tmp_path / "clean")
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    seen: dict[str, list[bytes]] = {}
    stop = threading.Event()

    def outsider() -> None:
        time.sleep(0.5)
        with open_session(ZenohOptions(connect=[endpoint])) as s:
            s.declare_subscriber(
                "platoon/p1/veh/*/bsm",
                lambda x: seen.setdefault(str(x.key_expr), []).append(x.payload.to_bytes()),
                allowed_origin=zenoh.Locality.REMOTE,  # not our own injections
            )
            watching = None
            k = 0
            while not stop.is_set():
                if watching is None and seen:  # the agents run: only now watch their telemetry
                    watching = s.declare_subscriber(
                        "platoon/p1/veh/*/state",
                        lambda x: seen.setdefault(str(x.key_expr), []).append(x.payload.to_bytes()),
                    )
                s.put(bsm_key("p1", 2), b"\x95garbage" + bytes([k % 256]))
                own = seen.get(bsm_key("p1", 2))
                if own:
                    s.put(bsm_key("p1", 2), own[0])  # a replay of a genuine BSM
                    forged = bytearray(own[-1])
                    forged[-70] ^= 0xFF  # inside the signature
                    s.put(bsm_key("p1", 2), bytes(forged))
                k += 1
                time.sleep(0.01)

    th = threading.Thread(target=outsider)
    th.start()
    try:
        attacked = run_process(cfg, ZenohOptions(listen=[endpoint]), workdir=tmp_path / "attacked")
    finally:
        stop.set()
        th.join()
    assert same_traces(clean, attacked)
    assert {bsm_key("p1", i) for i in range(4)} <= set(seen)
    # Telemetry flows once somebody subscribes, even after the start (the agents build it
    # only then): 20 Hz in simulated time, with what a dashboard shows.
    for i in range(4):
        states = [json.loads(b) for b in seen[f"platoon/p1/veh/{i}/state"]]
        assert len(states) > 50 and all(st["vehicle"] == i for st in states)
        assert {"v_mps", "gap_m", "mode", "members"} <= states[-1].keys()
        steps = np.diff([st["t_s"] for st in states])
        assert np.median(steps) == pytest.approx(0.05)
    reasons = attacked.v2v.rejected_by_reason
    assert reasons.get("malformed", 0) > 10
    # The replayed and the forged copies carry a genuine BSM's generation time: screened out as
    # replays once that BSM was verified, failing their signature if they came before it.
    assert reasons.get("replay", 0) + reasons.get("bad_signature", 0) > 10
    assert clean.v2v.rejected == 0


@pytest.mark.realtime
def test_realtime_run_reports_timing(tmp_path: Path) -> None:
    """The world's timing against the followers' own reports (the files beside their logs, not
    what the world received over Zenoh), with what the loop (``platoon.agent.main``'s
    ``run_realtime``) guarantees: each cycle either overruns its deadline (counted, no sleep)
    or sleeps to it and measures how late it woke, so misses + jitter samples = cycles; a
    sleep ends no earlier than its deadline (a monotonic-clock sleep, its timeout rounded up),
    so no sample is negative; a percentile of the pooled samples lies between their smallest
    and largest."""
    cfg = sim_config(vehicles=3, duration_s=3.0)
    r = run_process(cfg, realtime=True, workdir=tmp_path)
    s = summarize(r)
    assert not s.collision
    timing = s.timing
    assert timing.realtime_factor == pytest.approx(1.0, abs=0.1)
    reports = [json.loads((tmp_path / f"agent-{i}.json").read_text()) for i in (1, 2)]
    for rep in reports:
        jitter = rep["loop_jitter_ms"]
        assert jitter["n"] + rep["deadline_misses"] == rep["cycles"] > 0
        assert min(jitter["lo_ms"].values()) >= 0.0
    misses = sum(rep["deadline_misses"] for rep in reports)
    cycles = sum(rep["cycles"] for rep in reports)
    assert timing.deadline_miss_ratio == misses / cycles
    assert 0.0 <= timing.deadline_miss_ratio < 1.0  # (some cycle slept: there are samples)
    smallest = min(min(rep["loop_jitter_ms"]["lo_ms"].values()) for rep in reports)
    largest = max(rep["loop_jitter_ms"]["max_ms"] for rep in reports)
    # A woken thread is late by the kernel's timer slack (50 us by default) and the
    # scheduler's latency: at least 1 % of the wake-ups are late by more than nothing.
    p99 = timing.loop_jitter_ms_p99
    assert smallest <= p99 <= largest and p99 > 0.0


def test_external_agents_join_and_run(tmp_path: Path) -> None:
    """--external-agents: the world spawns nothing, writes each agent's configuration and keys,
    and waits for the agents to join; here they are started by hand, as on other hosts."""
    import subprocess

    cfg = sim_config(vehicles=3, duration_s=5.0)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    result: dict[str, object] = {}

    def world() -> None:
        result["r"] = run_process(
            cfg, ZenohOptions(listen=[endpoint]), external_agents=True, workdir=tmp_path
        )

    th = threading.Thread(target=world)
    th.start()
    deadline = time.monotonic() + 30
    while not (tmp_path / "agent-2.toml").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    # The command lines the world prints for the user ("waiting for: ..."), run here.
    procs = [subprocess.Popen(agent_argv(i, endpoint, tmp_path / "certs")) for i in range(3)]
    th.join(timeout=120)
    for p in procs:
        p.wait(timeout=30)  # they stop when the world's clock does: here, at SIGTERM or end
    r = result["r"]
    s = summarize(r)  # type: ignore[arg-type]
    assert not s.collision and s.sim_s == pytest.approx(5.0)


@pytest.mark.realtime
def test_world_counts_only_its_own_runs_reports() -> None:
    """A report from another run (same platoon name on a shared network), or one without an
    agent report's fields, is not counted; the run's own is."""
    from platoon.agent.protocol import REPORT_ENCODER, AgentReport, LoopJitter, report_key
    from platoon.histogram import MsHistogram
    from platoon.sim.backends.process import _Reports
    from platoon.v2v.neighbours import LinkStats

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    world = open_session(ZenohOptions(listen=[endpoint]))
    other = open_session(ZenohOptions(connect=[endpoint]))
    reports = _Reports("this-run")
    sub = world.declare_subscriber(report_key("p1", "*"), reports.on_report)
    try:
        time.sleep(0.5)

        def report(vehicle: int, run_id: str) -> bytes:
            return REPORT_ENCODER.encode(
                AgentReport(
                    vehicle,
                    run_id,
                    10,
                    1,
                    1,
                    0,
                    LinkStats(1, 0, MsHistogram(), 1, {}),
                    0,
                    None,
                    LoopJitter(),
                )
            )

        other.put(report_key("p1", 1), report(1, "an-old-run"))
        other.put(report_key("p1", 2), json.dumps({"vehicle": 2, "run_id": "this-run"}))
        other.put(report_key("p1", 4), report(3, "this-run"))  # under another vehicle's key
        other.put(report_key("p1", 3), report(3, "this-run"))
        reports.wait({3}, 5.0)
        time.sleep(0.3)
        assert sorted(reports.received) == [3]
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        other.close()  # type: ignore[no-untyped-call]
        world.close()  # type: ignore[no-untyped-call]


def test_lookahead_reaches_process_agents_and_gives_the_inproc_trace(tmp_path: Path) -> None:
    """R = 2: each agent process gets its far vehicle in the signed run configuration,
    subscribes to it, waits for its BSMs in lockstep, and the trace is the in-process one's
    (which differs from R = 1's: the far terms act)."""
    # (a moving start: both backends' agents start from their first reading)
    cfg = sim_config(scenario="sinusoid", vehicles=4, duration_s=8.0, latency_ms=50.0, lookahead=2)
    proc = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    assert same_traces(proc, inproc)
    told = msgspec.toml.decode((tmp_path / "agent-3.toml").read_bytes(), type=AgentRunConfig)
    assert told.agent.lookahead == [AheadVehicle(1, 2)]
    r1 = run_inproc(msgspec.structs.replace(cfg, backend="inproc", lookahead=1))
    assert not np.array_equal(r1.trace.a_des_mps2[:, 2:], inproc.trace.a_des_mps2[:, 2:])
    assert np.array_equal(r1.trace.a_des_mps2[:, :2], inproc.trace.a_des_mps2[:, :2])


def test_a_radar_that_drops_out_is_the_same_fault_in_both_backends(tmp_path: Path) -> None:
    """``--fault radar-dropout``: the world stops vehicle 2's radar frames (process) or scans
    (in-process); its agent judges the silence from its scans in both (the core's), latches
    the fault after three scans and stops under control: the same trace and events."""
    cfg = sim_config(vehicles=4, duration_s=8.0, faults=["radar-dropout:2@3-8"])
    proc = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    assert same_traces(proc, inproc)
    sp, si = summarize(proc), summarize(inproc)
    assert without_timing(sp) == without_timing(si)
    faults = [e for e in sp.events if e.kind == "fault"]
    assert [(e.vehicle, e.detail) for e in faults] == [(2, "radar: silent, controlled stop")]
    # The last scan at 2.95 s, three scan periods of silence after it: 3.1 s (the next cycle).
    assert 3.1 < faults[0].t_s <= 3.12 and not sp.collision
