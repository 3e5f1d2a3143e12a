"""The process backend: one ``platoon-agent`` OS process per vehicle, everything over Zenoh.

The runner embeds a Zenoh peer on loopback (no router to start), writes the platoon's keys and
one agent configuration per vehicle, spawns the agents (or, with ``--external-agents``, waits
for them to join), and then owns the world: each tick it puts every car's sensor frames on that
car's CAN transport (``platoon.sim.can_transport``), takes the drive-by-wire commands back, and
steps the plants (``platoon.sim.world``, the physics the in-process backend steps too).

Lockstep: a tick ends when every live agent's heartbeat for it has arrived; simulated time then
advances, so the run is deterministic and faster than real time. ``--realtime``: the world
ticks on the wall clock with absolute deadlines and the agents run their own fixed-rate loops.
Faults: ``kill-agent:ID@T`` sends SIGKILL to that agent at simulated time T (its car's
drive-by-wire watchdog then brakes it to a stop); v2v blackouts are applied by every receiver.
Agents' stdout/stderr and JSON reports stay in the run's work folder, readable if a run dies.
"""

from __future__ import annotations

import json
import secrets
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from platoon.agent import can_io
from platoon.agent.can_io import Codec
from platoon.agent.main import READY_TICK, AgentRunConfig, report_key
from platoon.config import KillFault, SimConfig, to_toml
from platoon.errors import ConfigError, PlatoonError
from platoon.sim.can_transport import (
    BATCH_DECODER,
    BATCH_ENCODER,
    broadcast_key,
    can_key,
    world_key,
)
from platoon.sim.scenarios import make_scenario
from platoon.sim.trace import RunResult
from platoon.sim.world import World, agent_config
from platoon.v2v.neighbours import summarize_v2v
from platoon.v2v.security import SIMULATOR_CN, load_vehicle_certs, make_platoon_pki, write_pki
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session, tls_files

READY_TIMEOUT_S = 60.0
TICK_TIMEOUT_S = 10.0
REPORT_TIMEOUT_S = 10.0
REPORT_KEYS = {"vehicle", "cycles", "v2v", "deadline_misses", "lockstep_bsm_waits_timed_out"}


class AgentError(PlatoonError):
    """An agent did not start or stopped answering."""


class _Inbox:
    """Frames from the agents, per vehicle (callbacks only append).

    ``wait_for(wanted)`` sleeps until every vehicle in ``wanted`` has sent a batch since the
    last wait: one wake-up of the world per lockstep round, not one per agent."""

    def __init__(self, n: int) -> None:
        self.frames: list[deque[tuple[int, bytes]]] = [deque() for _ in range(n)]
        self._cond = threading.Condition()
        self._fresh: set[int] = set()
        self._wanted: set[int] = set()

    def on_batch(self, sample: Any) -> None:
        key = str(sample.key_expr).split("/")
        try:
            vid = int(key[4])
            frames = BATCH_DECODER.decode(sample.payload.to_bytes())
        except (ValueError, IndexError, msgspec.DecodeError, msgspec.ValidationError):
            return
        if 0 <= vid < len(self.frames):
            with self._cond:
                self.frames[vid].extend(frames)
                self._fresh.add(vid)
                if self._wanted and self._wanted <= self._fresh:
                    self._cond.notify()

    def wait_for(self, wanted: set[int], timeout_s: float) -> None:
        with self._cond:
            self._wanted = wanted
            self._cond.wait_for(lambda: wanted <= self._fresh, timeout_s)
            self._wanted = set()
            self._fresh.clear()


class _Reports:
    """The agents' end-of-run reports, by vehicle id (the callback only stores)."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.received: dict[int, dict[str, Any]] = {}
        self._cond = threading.Condition()

    def on_report(self, sample: Any) -> None:
        try:
            vid = int(str(sample.key_expr).split("/")[3])
            report = json.loads(sample.payload.to_bytes())
        except (ValueError, IndexError):
            return
        if not isinstance(report, dict) or report.get("vehicle") != vid:
            return
        if report.get("run_id") != self.run_id:
            return  # another run's agent (same platoon name on a shared network)
        if not report.keys() >= REPORT_KEYS:
            return  # not an agent's report (or another version's): not counted
        with self._cond:
            self.received[vid] = report
            self._cond.notify_all()

    def wait(self, vehicles: set[int], timeout_s: float) -> None:
        with self._cond:
            self._cond.wait_for(lambda: vehicles <= self.received.keys(), timeout_s)


def run_process(
    config: SimConfig,
    zenoh_opts: ZenohOptions | None = None,
    kills: list[KillFault] | None = None,
    realtime: bool = False,
    external_agents: bool = False,
    workdir: Path | None = None,
    certs: Path | None = None,
) -> RunResult:
    """``certs``: a platoon-keys folder to use (vehicles 0..N-1 and ``sim``), as a router
    across hosts requires; by default the run makes its own in ``<workdir>/certs``."""
    dt = config.control.dt_s
    scenario = make_scenario(config.scenario, config.seed, dt, config.leader_profile)
    world = World(config, scenario)
    n = world.n
    work = Path(workdir or tempfile.mkdtemp(prefix="platoon-run-"))
    work.mkdir(parents=True, exist_ok=True)
    if certs is None:
        certs = work / "certs"
        write_pki(certs, make_platoon_pki(config.platoon, list(range(n))))
    else:
        missing = sorted(set(range(n)) - set(load_vehicle_certs(certs)))
        if missing:
            raise ConfigError(f"--certs {certs}: no certificate for vehicles {missing}")
    run_id = secrets.token_hex(8)
    for i in range(n):
        run = AgentRunConfig(
            agent=agent_config(config, i), v2v=config.v2v, seed=config.seed, run_id=run_id
        )
        (work / f"agent-{i}.toml").write_bytes(to_toml(run))
    opts = zenoh_opts or ZenohOptions()
    if opts.mode == "client":
        # Across hosts: the world and the agents are clients of the routers in --zenoh-connect.
        if not opts.connect:
            raise ConfigError("--zenoh-mode client needs --zenoh-connect (a router's endpoint)")
        listen: list[str] = []
        endpoint = opts.connect[0]
    else:
        # A peer on loopback: agents connect to its first --zenoh-listen endpoint, or a free port.
        listen = list(opts.listen) or [f"tcp/127.0.0.1:{free_tcp_port()}"]
        endpoint = listen[0]
    session = open_session(
        ZenohOptions(
            mode=opts.mode,
            connect=opts.connect,
            listen=listen,
            config_file=opts.config_file,
            tls=tls_files(certs, SIMULATOR_CN, [*opts.connect, *listen]),
        )
    )
    world_token = session.liveliness().declare_token(world_key(config.platoon))
    inbox = _Inbox(n)
    agent_reports = _Reports(run_id)
    report_sub = session.declare_subscriber(
        report_key(config.platoon, "*"), agent_reports.on_report
    )
    broadcast = session.declare_publisher(
        broadcast_key(config.platoon),
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    sub = session.declare_subscriber(can_key(config.platoon, "*", "tx"), inbox.on_batch)
    codec = Codec()
    car_frames = _CarFrames(codec)
    agent_frames = _AgentFrames(codec)
    procs: dict[int, subprocess.Popen[bytes]] = {}
    logs = []
    dead: set[int] = set()
    started = False
    try:
        if external_agents:
            for i in range(n):
                argv = agent_argv(work, i, endpoint, realtime, False, opts.mode, certs)
                sys.stderr.write("waiting for: " + shlex.join(argv) + "\n")
        else:
            for i in range(n):
                log = open(work / f"agent-{i}.log", "wb")  # noqa: SIM115 - closed in finally
                logs.append(log)
                argv = [
                    *agent_argv(work, i, endpoint, realtime, mode=opts.mode, certs=certs),
                    "--report",
                    str(work / f"agent-{i}.json"),
                ]
                procs[i] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        _wait_ready(inbox, agent_frames, n, procs, work)
        time.sleep(0.5)  # let the agents' V2V subscriptions settle
        kill_at = {round(k.t_s / dt): k.vehicle for k in (kills or [])}
        started = True
        counts = [-1] * n
        wall0 = time.perf_counter()
        period_ns = round(dt * 1e9)
        next_ns = time.monotonic_ns()
        # Lockstep runs in rounds that end at a command tick (every 2nd tick: the agents' 50 Hz):
        # the ticks before it need no answer (the cars hold their commands), so a round's frames
        # travel in one message and its answers in one batch per agent. Real time: every tick.
        period = 1 if realtime else agent_config(config, 0).command_period_cycles
        k = 0
        done = -1  # the last tick recorded whole (state, reports, commands)
        try:
            while True:
                last = k if k % period == 0 else min(world.steps, k + period - k % period)
                # A kill ends the round before its tick: the agent must have run every tick
                # before it, and none after.
                last = min([last] + [t - 1 for t in kill_at if k < t <= last])
                ticks: list[int] = []
                per_car: list[list[tuple[int, bytes]]] = [[] for _ in range(n)]
                for t in range(k, last + 1):
                    world.sense(t)
                    if t in kill_at:
                        vid = kill_at[t]
                        proc = procs.get(vid)
                        if proc is not None and proc.poll() is None:
                            proc.send_signal(signal.SIGKILL)
                        dead.add(vid)
                        world.event(t, vid, "fault", f"kill-agent {vid} (SIGKILL)")
                    car_frames.tick(world, t, per_car)
                    ticks.append(t)
                    if world.collision or t == last:
                        break
                    world.advance(t)
                broadcast.put(BATCH_ENCODER.encode(per_car))
                t_end = ticks[-1]
                if realtime:
                    reports = _drain(inbox, agent_frames, n)
                else:
                    reports = _collect(inbox, agent_frames, t_end, n, dead, procs, world)
                for i in range(1, n):
                    rep = reports[i]
                    hbs = rep.get("hbs", {})
                    cmd = rep.get("cmd")
                    if cmd is not None and cmd[2] != counts[i]:
                        counts[i] = cmd[2]
                        world.command(i, t_end, cmd[0], cmd[1])
                    for t in ticks:
                        hb = rep.get("hb") if realtime else hbs.get(t)
                        if hb is not None:
                            world.report(i, t, hb[1], can_io.MODE_NAMES.get(hb[0], "safe-stop"))
                        else:
                            mode = "safe-stop" if i in dead else world.modes[i] or "acc"
                            world.report(i, t, 0.0, mode)
                if world.end_of_step(t_end):
                    done = t_end
                    break
                world.advance(t_end)
                done = t_end
                k = t_end + 1
                if realtime:
                    next_ns += period_ns
                    delay = next_ns - time.monotonic_ns()
                    if delay > 0:
                        time.sleep(delay / 1e9)
        except KeyboardInterrupt:
            # Ctrl-C: keep what ran (the run folder is still written), end at the last whole tick.
            world.event(max(done, 0), -1, "interrupted", "the run was stopped by the user")
            world.k_done = max(done, 0)
        wall = time.perf_counter() - wall0
    finally:
        # The end of the run, for every agent (spawned or external): a clock frame with the
        # READY tick means "stop" (they leave their safe state and exit).
        stop = car_frames.clock(READY_TICK, 0)
        broadcast.put(BATCH_ENCODER.encode([[(can_io.SIM_CLOCK, stop)]] * n))
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()
        # Every agent still running publishes its report as it exits (from any host).
        if started:  # (not from agents killed by a signal: they had no time to send one)
            signalled = {
                i for i, p in procs.items() if p.returncode is not None and p.returncode < 0
            }
            agent_reports.wait(set(range(1, n)) - dead - signalled, REPORT_TIMEOUT_S)
        report_sub.undeclare()  # type: ignore[no-untyped-call]
        world_token.undeclare()  # type: ignore[no-untyped-call]
        sub.undeclare()  # type: ignore[no-untyped-call]
        broadcast.undeclare()  # type: ignore[no-untyped-call]
        session.close()  # type: ignore[no-untyped-call]
    v2v, timing = _summarize_reports(agent_reports.received, n)
    result = RunResult(
        config,
        scenario,
        world.trace(),
        world.collision,
        world.events,
        v2v,
        wall,
        world.k_done,
        timing,
    )
    return result


def agent_argv(
    work: Path,
    vehicle: int,
    endpoint: str,
    realtime: bool,
    python: bool = True,
    mode: str = "peer",
    certs: Path | None = None,
) -> list[str]:
    """The command line of vehicle ``vehicle``'s agent for a run whose folder is ``work``
    (``python``: through this interpreter, else the console script a user types; ``mode``:
    the world's Zenoh mode, which the agents share)."""
    head = [sys.executable, "-m", "platoon.agent.main"] if python else ["platoon-agent"]
    argv = [
        *head,
        "--id",
        str(vehicle),
        "--config",
        str(work / f"agent-{vehicle}.toml"),
        "--certs",
        str(certs or work / "certs"),
        "--zenoh-connect",
        endpoint,
    ]
    if mode != "peer":
        argv += ["--zenoh-mode", mode]
    return argv if realtime else [*argv, "--lockstep"]


class _CarFrames:
    """Each car's CAN traffic for a tick, closed by the simulator's clock frame (packers made
    once: this runs for every car and tick, on the lockstep round's critical path)."""

    def __init__(self, codec: Codec) -> None:
        self.speed = codec.packer(can_io.STEERING_REPORT, "SPEED")
        self.accel = codec.packer(can_io.ACCEL, "ACCEL_X")
        self.gnss = codec.packer(can_io.GNSS, "POS_X")
        self.clock = codec.packer(can_io.SIM_CLOCK, "TICK", "TIME_MS")
        self.no_track = codec.packer(can_io.RADAR_FIRST, "TRACK_STATUS")(can_io.TRACK_NONE)
        self.track = codec.packer(
            can_io.RADAR_FIRST,
            "TRACK_STATUS",
            "TRACK_RANGE",
            "TRACK_ANGLE",
            "TRACK_RANGE_RATE",
            "TRACK_WIDTH",
        )

    def tick(self, world: World, k: int, per_car: list[list[tuple[int, bytes]]]) -> None:
        clock = (can_io.SIM_CLOCK, self.clock(k, round(k * world.dt * 1000)))
        radar = world.radar_due(k)
        for i, frames in enumerate(per_car):
            frames.append((can_io.STEERING_REPORT, self.speed(world.v[i] * can_io.KMH_PER_MPS)))
            frames.append((can_io.ACCEL, self.accel(world.a[i])))
            frames.append((can_io.GNSS, self.gnss(world.x[i])))
            if i > 0 and radar:
                tr = world.radar(i)
                data = (
                    self.no_track
                    if tr is None
                    else self.track(
                        can_io.TRACK_UPDATED, tr.range_m, tr.angle_deg, tr.range_rate_mps, 2.0
                    )
                )
                frames.append((can_io.RADAR_FIRST, data))
            frames.append(clock)


class _AgentFrames:
    """Reads an agent's frames: commands (throttle, brake, count) and heartbeats (mode, a_des)
    (unpackers made once: this runs on the lockstep round's critical path)."""

    def __init__(self, codec: Codec) -> None:
        self.throttle = codec.unpacker(can_io.THROTTLE_CMD, "EN", "PCMD", "COUNT")
        self.brake = codec.unpacker(can_io.BRAKE_CMD, "EN", "PCMD", "COUNT")
        self.heartbeat = codec.unpacker(can_io.HEARTBEAT, "TICK", "MODE", "A_DES")

    def parse(self, frames: deque[tuple[int, bytes]], out: dict[str, Any]) -> int | None:
        """Fold an agent's frames into ``out`` (cmd: (throttle, brake, count); hb: (mode,
        a_des); hbs: per tick); returns the tick of the last heartbeat seen."""
        tick = None
        while frames:
            fid, data = frames.popleft()
            if fid == can_io.THROTTLE_CMD:
                if (v := self.throttle(data)) is not None and v[0]:
                    out["thr"] = (v[1], v[2])
            elif fid == can_io.BRAKE_CMD:
                if (v := self.brake(data)) is not None and v[0]:
                    out["brk"] = (v[1], v[2])
            elif fid == can_io.HEARTBEAT and (v := self.heartbeat(data)) is not None:
                t = v[0]
                if t < READY_TICK - 1:
                    out["hb"] = (v[1], v[2])
                    out.setdefault("hbs", {})[t] = out["hb"]
                    tick = t
        thr, brk = out.get("thr"), out.get("brk")
        if thr is not None and brk is not None and thr[1] == brk[1]:
            out["cmd"] = (thr[0], brk[0], thr[1])
        return tick


def _drain(inbox: _Inbox, parser: _AgentFrames, n: int) -> list[dict[str, Any]]:
    """Real time: whatever the agents sent since the last tick."""
    reports: list[dict[str, Any]] = [{} for _ in range(n)]
    for i in range(n):
        parser.parse(inbox.frames[i], reports[i])
    return reports


def _collect(
    inbox: _Inbox,
    parser: _AgentFrames,
    k: int,
    n: int,
    dead: set[int],
    procs: dict[int, subprocess.Popen[bytes]],
    world: World,
) -> list[dict[str, Any]]:
    """Lockstep: wait for tick k's heartbeat of every live agent."""
    reports: list[dict[str, Any]] = [{} for _ in range(n)]
    waiting = {i for i in range(n) if i not in dead}
    deadline = time.monotonic() + TICK_TIMEOUT_S
    next_liveness = time.monotonic() + 0.05
    inbox.wait_for(set(waiting), 0.05)
    while waiting:
        for i in list(waiting):
            if parser.parse(inbox.frames[i], reports[i]) == k:
                waiting.discard(i)
        if not waiting:
            break
        if time.monotonic() > next_liveness:  # only when an agent is late: is it still there?
            next_liveness = time.monotonic() + 0.05
            for i in list(waiting):
                if i in procs and procs[i].poll() is not None:
                    dead.add(i)
                    waiting.discard(i)
                    world.event(k, i, "fault", f"agent {i} exited with {procs[i].returncode}")
        if time.monotonic() > deadline:
            for i in waiting:
                dead.add(i)
                world.event(k, i, "fault", f"agent {i} did not answer tick {k}")
            break
        inbox.wait_for(set(waiting), 0.05)
    return reports


def _wait_ready(
    inbox: _Inbox,
    parser: _AgentFrames,
    n: int,
    procs: dict[int, subprocess.Popen[bytes]],
    work: Path,
) -> None:
    ready: set[int] = set()
    deadline = time.monotonic() + READY_TIMEOUT_S
    while len(ready) < n:
        for i in range(n):
            frames = inbox.frames[i]
            while frames:
                fid, data = frames.popleft()
                if fid == can_io.HEARTBEAT:
                    hb = parser.heartbeat(data)
                    if hb is not None and hb[0] == READY_TICK:
                        ready.add(i)
            proc = procs.get(i)
            if proc is not None and proc.poll() is not None:
                tail = _tail(work / f"agent-{i}.log")
                raise AgentError(
                    f"agent {i} exited with {proc.returncode} before the start: {tail}"
                )
        if time.monotonic() > deadline:
            missing = sorted(set(range(n)) - ready)
            raise AgentError(f"agents {missing} did not join within {READY_TIMEOUT_S:.0f} s")
        time.sleep(0.01)


def _tail(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no log)"
    return lines[-1] if lines else "(empty log)"


def _summarize_reports(
    received: dict[int, dict[str, Any]], n: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The followers' V2V statistics and loop timing, from the reports the agents published
    (a killed agent sends none)."""
    stats = []
    cycles = misses = 0
    jitter: list[float] = []
    timeouts = 0
    for i in range(1, n):
        r = received.get(i)
        if r is None:
            continue
        stats.append(r["v2v"])
        cycles += r["cycles"]
        misses += r["deadline_misses"]
        timeouts += r["lockstep_bsm_waits_timed_out"]
        jitter.extend(r.get("loop_jitter_ms", []))
    v2v = summarize_v2v(stats, timeouts)
    timing = {
        "deadline_miss_ratio": misses / cycles if cycles and jitter else None,
        # Over every agent's cycles together (the platoon's loops, pooled).
        "loop_jitter_ms_p99": float(np.percentile(jitter, 99)) if jitter else None,
    }
    return v2v, timing
