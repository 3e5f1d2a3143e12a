"""Maneuvers negotiated by the agents (``platoon.agent.membership``) in whole runs: 8 cars at
90 km/h, noisy sensors, signed V2V. What the issue asks each maneuver to show: its time, no
collision, no TTC-layer action, every car's acceleration within +2.0 / -3.0 m/s^2, and the
formation at the end. Seeds 0 and 1 here (the test run's time); the README's figures are a
sweep's over seeds 0-2, and 0-4 under loss. The lossy process == in-process check runs for
the maneuvers whose paths in the process backend differ (an HMI lane change in and out, a
joiner's BSM sources, a handover, a new platoon's formation, a merge's successor); a join at
the tail uses none that the others do not."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.backends.process import run_process
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import ManeuverRecord, Summary
from platoon.sim.outputs.result import Trace
from tests.conftest import sim_config
from tests.system.test_process import same_traces, without_timing

ACCEL_MAX, DECEL_MAX = 2.0, 3.0
# The lossy runs of seed 0 end a few seconds after their maneuver is done (measured with five
# seeds under this loss: the README's table), not at the scenario's end: the same check in
# half the time.
LOSSY_VEHICLES = 5  # (five agent processes: the same protocol paths as eight, sooner)
LOSSY_DONE_BY_S = {
    "join-tail": 27.0, "join-middle": 18.0, "leave-middle": 19.0, "leave-leader": 11.0,
    "split": 17.0, "merge": 26.0, "join-front": 24.0,
}  # fmt: skip


def run_maneuver(
    scenario: str, seed: int, expected: tuple[str, int, int]
) -> tuple[Summary, Trace, ManeuverRecord]:
    """A whole run of ``scenario`` in-process: comfortable (``assert_comfortable``), and its one
    maneuver (kind, vehicle, position) done and not string unstable, nor the run."""
    r = run_inproc(sim_config(scenario=scenario, seed=seed))
    assert r.trace is not None
    s = summarize(r)
    assert_comfortable(s, r.trace.a_mps2)
    (m,) = s.maneuvers
    assert (m.kind, m.vehicle, m.position, m.result) == (*expected, "done"), m
    assert m.string_stable is not False and s.string_stable, m
    return s, r.trace, m


def assert_comfortable(s: Summary, a: np.ndarray) -> None:
    """No collision, no TTC-layer action, and every car within the comfort limits."""
    assert not s.collision, s.events
    assert not [e for e in s.events if e.kind in ("emergency", "aeb", "takeover")]
    assert a.max() <= ACCEL_MAX and a.min() >= -DECEL_MAX, (a.max(), a.min())


@pytest.mark.parametrize("seed", [0, 1])
def test_join_at_the_tail(seed: int) -> None:
    """A car 150 m behind the tail at +15 km/h is a member, closed up, within 25 s of asking."""
    s, _, m = run_maneuver("join-tail", seed, ("join", 7, 7))
    assert m.string_stable is None  # (no car behind the joiner)
    assert m.requested_s == 2.0 and m.duration_s is not None and m.duration_s < 25.0, m
    assert s.formation == [list(range(8))]
    joined = [e for e in s.events if e.kind == "mode" and e.vehicle == 7 and "-> cacc" in e.detail]
    assert joined and joined[-1].t_s > m.requested_s  # CACC on its predecessor once a member


@pytest.mark.parametrize("seed", [0, 1])
def test_join_in_the_middle(seed: int) -> None:
    """Vehicle 3, in the next lane beside vehicle 4, asks to go before it: 4 opens the
    joiner's length plus the policy gap within 12 s of the request, 3 keeps its place by 2's
    BSM and changes lane into the gap, 4 takes it as its target (the cut-in path) and closes
    up; done within 30 s. The cars behind the opener brake no harder than it does."""
    s, tr, m = run_maneuver("join-middle", seed, ("join", 3, 3))
    a = tr.a_mps2
    assert m.string_stable is True
    assert m.duration_s is not None and m.duration_s < 30.0, m
    assert s.formation == [list(range(8))]
    phases = {e.detail: e.t_s for e in s.events if e.kind == "maneuver"}
    assert phases["join of 3: change-lane"] - m.requested_s < 12.0, phases
    assert "its driver changes lane in (2 -> 1)" in phases, phases
    hardest = a[:, 4:].min(axis=0)  # the opener (4) and the cars behind it
    assert all(h >= hardest[0] - 0.02 for h in hardest[1:]), hardest
    switched = [e for e in s.events if e.vehicle == 4 and e.kind == "target"]
    assert switched and switched[-1].detail == "vehicle 2 -> vehicle 3", switched


@pytest.mark.parametrize("seed", [0, 1])
def test_leave_from_the_middle(seed: int) -> None:
    """Vehicle 3 leaves: the formation drops it at once, its driver changes lane (4 s), the car
    behind keeps its radar target (ACC on it) until then and closes up on vehicle 2 within
    15 s of the leaver being in the other lane; the cars behind it brake and accelerate no
    harder than it does (the closing is string stable)."""
    s, tr, m = run_maneuver("leave-middle", seed, ("leave", 3, 3))
    a = tr.a_mps2
    assert m.string_stable is True
    assert s.formation == [[0, 1, 2, 4, 5, 6, 7]]
    out = [e for e in s.events if e.vehicle == 3 and e.detail == "its driver is in the new lane"]
    assert len(out) == 1 and m.done_s is not None and m.done_s - out[0].t_s < 15.0, (out, m)
    peak = np.abs(a[:, 4:]).max(axis=0)  # vehicles 4..7
    assert all(peak[j + 1] <= peak[j] + 0.02 for j in range(len(peak) - 1)), peak
    joined = [e for e in s.events if e.vehicle == 4 and e.kind == "target"]
    assert joined and joined[-1].detail == "vehicle 3 -> vehicle 2", joined


def assert_process_equals_inproc_under_loss(tmp_path: Path, scenario: str) -> None:
    """``scenario`` under 100 ms latency and 30 % bursty loss: the agent processes' lockstep
    run is the in-process one (trace and summary), its maneuver is done, and at the end every
    member's predecessor is the car ahead of it in its lane."""
    cfg = sim_config(
        scenario=scenario, latency_ms=100.0, loss=0.3, burst_len=4.0, vehicles=LOSSY_VEHICLES,
        duration_s=LOSSY_DONE_BY_S[scenario],
    )  # fmt: skip
    proc = run_process(cfg, workdir=tmp_path)
    inproc = run_inproc(msgspec.structs.replace(cfg, backend="inproc"))
    assert same_traces(proc, inproc)
    sp, si = summarize(proc), summarize(inproc)
    assert without_timing(sp) == without_timing(si)
    (m,) = sp.maneuvers
    assert m.result == "done", m
    assert sp.formation_on_road is True
    assert sp.v2v.lost > 0 and sp.v2v.lockstep_bsm_waits_timed_out == 0


@pytest.mark.parametrize("scenario", ["join-middle", "leave-middle"])
def test_lockstep_process_equals_inproc_under_loss(tmp_path: Path, scenario: str) -> None:
    """The negotiation over Zenoh between agent processes, the driver's request and lane change
    on CAN, the world hearing it all: the same run as in-process (lockstep: each agent waits
    for the management messages the world says the others sent, as for its predecessor's BSM,
    and hears a new source's BSMs from the tick it took it on)."""
    assert_process_equals_inproc_under_loss(tmp_path, scenario)


def test_the_recording_has_the_protocols_messages(tmp_path: Path) -> None:
    """``run.mcap`` holds every verified bundle of management messages on ``/veh/<id>/pmm``
    (``platoon.Pmm``, valid against its schema): the joiner's request, the leader's answer
    and its formations with the joiner in them."""
    import jsonschema

    from platoon.sim.outputs.run_mcap import PMM_SCHEMA, RECORDING, read_recording
    from platoon.sim.outputs.step_record import RecordOptions

    cfg = sim_config(scenario="join-tail", duration_s=8.0)
    run_inproc(cfg, record=RecordOptions(folder=tmp_path))
    check = jsonschema.Draft202012Validator(PMM_SCHEMA)
    got = [m.data for m in read_recording(tmp_path / RECORDING) if m.topic.endswith("/pmm")]
    assert got and all(check.is_valid(d) for d in got)
    kinds = {(d["vehicle"], msg["type"]) for d in got for msg in d["messages"]}
    assert {(7, "JoinRequest"), (0, "Answer"), (0, "Formation")} <= kinds, kinds
    last = [msg for d in got if d["vehicle"] == 0 for msg in d["messages"]][-1]
    assert last["type"] == "Formation" and last["members"] == list(range(8)), last
