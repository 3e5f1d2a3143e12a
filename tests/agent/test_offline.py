"""``platoon-perception`` on a recorded log: a lockstep ``curve`` run (process backend, 3 cars,
10 s) recorded by python-can's own ``can.logger`` (a subprocess on vehicle 2's platoon-sim
channel, as a user runs it) to BLF; the log's time stamps are the simulated times, and the
offline replay chooses, scan by scan, what the live agent reported on its AgentTarget frames
(0x0F1) in the same log: from the BLF, from the same log as ASC, and from the log without the
simulator's clock frames (a car's log, replayed on its time stamps)."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from platoon.agent import can_io
from platoon.agent.offline import main as perception_main
from platoon.agent.protocol import READY_TICK
from platoon.sim.backends.driver import run_rounds
from platoon.sim.backends.process import ProcessHost
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port
from tests.conftest import sim_config

VEHICLE = 2
DT_S = 0.01
DURATION_S = 10.0
SOURCES = ("seen", "synthetic", "held", "path")  # AgentTarget's LANES by value (its DBC comment)


@dataclass(frozen=True)
class Logged:
    blf: Path
    config: Path  # vehicle 2's run configuration, as the world handed it out
    messages: list[can.Message]


def _decode(msg: can.Message) -> dict[str, Any]:
    """Through cantools and the DBC directly (not the agent's codec, which is under test)."""
    d = can_io.layout().decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    assert isinstance(d, dict)
    return d


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Logged:
    work = tmp_path_factory.mktemp("canlog")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    blf = work / "run.blf"
    cfg = sim_config(scenario="curve", vehicles=3, duration_s=DURATION_S)
    run = ProcessHost(cfg, ZenohOptions(listen=[endpoint]), workdir=work / "run")
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "platoon-sim", "-c", f"p1/{VEHICLE}",
         "--bus-kwargs", f"connect={endpoint}", "-f", str(blf)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        # The logger is on the bus once the world's frames have a subscriber: only then start.
        deadline = time.monotonic() + 30.0
        while not run.broadcast.matching_status.matching:  # type: ignore[attr-defined]
            assert logger.poll() is None, logger.communicate()[0]
            assert time.monotonic() < deadline, "the logger never joined"
            time.sleep(0.02)
        run_rounds(run.world, run)
    finally:
        run.stop()  # (if it never started: run_rounds stops it otherwise)
        logger.send_signal(signal.SIGINT)  # how a user ends can.logger; it writes the file
        out, _ = logger.communicate(timeout=30)
    assert logger.returncode == 0, out
    assert not run.world.collision
    return Logged(blf, work / "run" / f"agent-{VEHICLE}.toml", list(can.LogReader(blf)))


def live_choices(messages: list[can.Message]) -> dict[int, tuple[Any, ...]]:
    """The live agent's AgentTarget frames, by tick: (target, naive, path, lanes)."""
    out = {}
    for m in messages:
        if m.arbitration_id == can_io.AGENT_TARGET:
            d = _decode(m)
            none = lambda v: None if v == can_io.NO_SLOT else v  # noqa: E731
            out[d["TICK"]] = (none(d["TARGET"]), none(d["NAIVE"]), none(d["PATH"]),
                              SOURCES[d["LANES"]])  # fmt: skip
    return out


PREFIX_S = 3.0  # the variants replay the log's first seconds only (the test budget)


def prefix(messages: list[can.Message], t_s: float = PREFIX_S) -> list[can.Message]:
    return [m for m in messages if m.timestamp <= t_s + 1e-6]


def until(choices: dict[int, tuple[Any, ...]], t_s: float = PREFIX_S) -> dict[int, Any]:
    return {k: v for k, v in choices.items() if k <= round(t_s / DT_S)}


def offline_choices(lines: str) -> dict[int, tuple[Any, ...]]:
    rows = [json.loads(line) for line in lines.splitlines()]
    out = {r["tick"]: (r["target"], r["naive"], r["path"], r["lanes"]) for r in rows}
    assert len(out) == len(rows)  # one line per scan
    return out


def test_the_log_carries_simulated_time_and_both_directions(logged: Logged) -> None:
    msgs = logged.messages
    assert {m.channel for m in msgs} == {VEHICLE}  # platoon-sim's p1/2, as the BLF keeps it
    ticks = []
    for m in msgs:
        if m.arbitration_id == can_io.SIM_CLOCK:
            tick = _decode(m)["TICK"]
            if tick != READY_TICK:
                ticks.append(tick)
                assert m.timestamp == pytest.approx(tick * DT_S, abs=1e-6)  # (BLF: ns, cut)
        elif m.arbitration_id in (can_io.HEARTBEAT, can_io.AGENT_TARGET):
            tick = _decode(m)["TICK"]
            if tick < READY_TICK - 1:  # the agent's: stamped with the tick it answers
                assert m.timestamp == pytest.approx(tick * DT_S, abs=1e-6)
    assert ticks == list(range(round(DURATION_S / DT_S) + 1))
    # Every frame the world sent sits on a tick's time; the stop frame closes the log's run.
    assert all(abs(m.timestamp / DT_S - round(m.timestamp / DT_S)) < 1e-4 for m in msgs)
    stops = [m for m in msgs if m.arbitration_id == can_io.SIM_CLOCK
             and _decode(m)["TICK"] == READY_TICK]  # fmt: skip
    assert stops and stops[0].timestamp == pytest.approx(DURATION_S, abs=1e-6)


def test_offline_replay_chooses_the_live_targets_scan_by_scan(logged: Logged) -> None:
    """As a user runs it (a subprocess), on the BLF, with the agent's run configuration."""
    out = subprocess.run(
        [sys.executable, "-m", "platoon.agent.offline", str(logged.blf), "--json",
         "--config", str(logged.config)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0 and out.stderr == "", out.stderr
    live = live_choices(logged.messages)
    offline = offline_choices(out.stdout)
    scans = round(DURATION_S / 0.05) + 1
    assert len(live) == scans and offline == live
    radar = {
        (round(m.timestamp / DT_S), m.arbitration_id - can_io.RADAR_FIRST): _decode(m)
        for m in logged.messages
        if can_io.RADAR_FIRST <= m.arbitration_id < can_io.RADAR_FIRST + can_io.RADAR_TRACKS
    }
    # Each scan offers a choice: the car ahead and others (traffic beside, roadside objects).
    # (In these 10 s on the straight before the first curve, the agent and both baselines all
    # take the car ahead, slot 0: the agreement is the decoding's, confirmation's and lane
    # source's, not that of a contested choice.)
    objects = Counter(tick for (tick, _), d in radar.items() if d["TRACK_STATUS"] != 0)
    assert len(objects) == scans and min(objects.values()) >= 2
    # The chosen slot's range and angle are the radar frame's of that scan.
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    for r in rows:
        if r["target"] is not None:
            d = radar[(r["tick"], r["target"])]
            assert r["range_m"] == pytest.approx(d["TRACK_RANGE"])
            assert r["angle_deg"] == pytest.approx(d["TRACK_ANGLE"])
            assert r["t_s"] == pytest.approx(r["tick"] * DT_S)


def test_same_choices_from_asc_and_from_a_log_without_clock_frames(
    logged: Logged, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """ASC (can.logger's other format), and a car's log: no simulator clock frames, cycles on
    the time stamps (the log's order is not quite time order: two Zenoh paths). The log's
    first seconds."""
    asc = tmp_path / "run.asc"
    noclock = tmp_path / "noclock.blf"
    with can.ASCWriter(asc) as wa, can.BLFWriter(noclock) as wb:
        for m in prefix(logged.messages):
            wa.on_message_received(m)
            if m.arbitration_id != can_io.SIM_CLOCK:
                wb.on_message_received(m)
    live = until(live_choices(logged.messages))
    assert len(live) == round(PREFIX_S / 0.05) + 1
    for log in (asc, noclock):
        assert perception_main([str(log), "--json", "--config", str(logged.config)]) == 0
        assert offline_choices(capsys.readouterr().out) == live, log.name


def test_a_log_of_two_cars_needs_vehicle_id(
    logged: Logged, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two cars' frames in one log (channels 2 and 5): which one is --vehicle-id's to say."""
    both = tmp_path / "both.blf"
    codec = can_io.Codec()
    with can.BLFWriter(both) as w:
        for m in prefix(logged.messages):
            # Car 5's copy first: its radar sees every object 40 deg off to the right (nothing
            # in its lane); mixed into car 2's, it would win (the guard drops the repeat).
            if m.arbitration_id != can_io.AGENT_TARGET:
                data = bytes(m.data)
                if can_io.RADAR_FIRST <= m.arbitration_id < can_io.RADAR_FIRST + 64:
                    d = _decode(m)
                    d["TRACK_ANGLE"] = 40.0
                    data = codec.encode_slow(m.arbitration_id, d)
                w.on_message_received(
                    can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                data=data, is_extended_id=False, channel=5)
                )  # fmt: skip
            w.on_message_received(m)
    assert perception_main([str(both), "--json"]) == 2
    assert "--vehicle-id" in capsys.readouterr().err
    assert perception_main([str(both), "--json", "--vehicle-id", "4"]) == 2
    assert "no frames on channel 4" in capsys.readouterr().err
    assert perception_main([str(both), "--json", "--config", str(logged.config),
                            "--vehicle-id", str(VEHICLE)]) == 0  # fmt: skip
    assert offline_choices(capsys.readouterr().out) == until(live_choices(logged.messages))
    assert perception_main([str(both), "--json", "--formed-start", "--vehicle-id", "5"]) == 0
    assert {c[0] for c in offline_choices(capsys.readouterr().out).values()} == {None}


def test_text_and_csv_output(
    logged: Logged, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --config: the defaults, with --formed-start (what the simulator tells its
    agents) and without."""
    log = tmp_path / "first.blf"
    with can.BLFWriter(log) as w:
        for m in prefix(logged.messages):
            w.on_message_received(m)
    live = until(live_choices(logged.messages))
    assert perception_main([str(log), "--formed-start"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["t_s", "tick", "target", "range_m", "angle_deg", "naive",
                                "path", "lanes"]  # fmt: skip
    assert len(lines) == 1 + len(live)
    _, tick, target, *_, lanes = lines[1].split()
    first = live[min(live)]
    assert int(tick) == min(live) and target == str(first[0]) and lanes == first[3]
    # Without the formed start the first scan's objects are not yet confirmed (M = N = 2):
    # the replay then differs from the live agent at that scan, and only there.
    csv_path = tmp_path / "scans.csv"
    assert perception_main([str(log), "--out", str(csv_path)]) == 0
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_s", "tick", "target", "range_m", "angle_deg", "naive", "path",
                             "lanes"]  # fmt: skip
    slot = lambda v: None if v == "" else int(v)  # noqa: E731
    unformed = {int(r["tick"]): (slot(r["target"]), slot(r["naive"]), slot(r["path"]),
                                 r["lanes"]) for r in rows}  # fmt: skip
    assert unformed.keys() == live.keys()
    assert {k for k in live if unformed[k] != live[k]} == {0}
    assert unformed[0][:3] == (None, None, None)


@pytest.mark.parametrize(
    ("name", "content", "args", "says"),
    [
        ("missing.blf", None, [], "no such file"),
        ("text.blf", b"not a log at all\n", [], "not a CAN log"),
        ("notes.txt", b"hello\n", [], "not a CAN log"),
        ("empty.asc", b"date Thu Dec 17 08:00:00 am 2026\nnothing here\n", [], "no CAN frames"),
        ("x.asc", b"", ["--lane-width", "0"], "--lane-width"),
        ("x.asc", b"", ["--lane-width", "nan"], "--lane-width"),
        ("x.asc", b"", ["--vehicle-id", "two"], "--vehicle-id"),
    ],
)
def test_bad_input_is_exit_2_and_one_line(
    tmp_path: Path, name: str, content: bytes | None, args: list[str], says: str,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    try:
        code = perception_main([str(path), *args])
    except SystemExit as exc:  # a usage error
        code = exc.code
    out = capsys.readouterr()
    assert code == 2
    assert len(out.err.splitlines()) == 1 and says in out.err, out.err
    assert out.out == ""
