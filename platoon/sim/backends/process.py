"""The process backend: one ``platoon-agent`` OS process per vehicle, everything over Zenoh.

The runner embeds a Zenoh peer on loopback (no router to start), writes the platoon's keys and
one agent configuration per vehicle, spawns the agents (or, with ``--external-agents``, waits
for them to join), and then owns the world: each tick it puts every car's sensor frames on that
car's CAN transport (``platoon.sim.backends.can_transport``), takes the drive-by-wire commands
back, and steps the plants (``platoon.sim.world.world``, the physics the in-process backend
steps too).

Lockstep: a tick ends when every live agent's heartbeat for it has arrived; simulated time then
advances, so the run is deterministic and faster than real time. ``--realtime``: the world
ticks on the wall clock with absolute deadlines and the agents run their own fixed-rate loops.
Faults: ``kill-agent:ID@T`` sends SIGKILL to that agent at simulated time T (its car's
drive-by-wire kit times out and hands it back to its driver and its own AEB,
``platoon.sim.car.takeover``); v2v blackouts are applied by every receiver.
Agents' stdout/stderr and JSON reports stay in the run's work folder, readable if a run dies.

:class:`ProcessHost` is this backend's host for the lockstep driver both backends share
(``platoon.sim.backends.driver``): ``start`` (spawn, wait until every agent is ready), each
round's frames out and answers back, ``stop`` (end-of-run frame, agents, reports, Zenoh) and
``result``; ``run_process`` builds one and has the driver run it.
"""

from __future__ import annotations

import contextlib
import secrets
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
import zenoh

from platoon.agent import can_io
from platoon.agent.can_io import Codec
from platoon.agent.core import LinkReport, bsm_period_cycles
from platoon.agent.protocol import (
    READY_TICK,
    REPORT_DECODER,
    AgentReport,
    AgentRunConfig,
    LoopJitter,
    config_key,
    report_key,
)
from platoon.agent.runconfig import nonce_of, sign_run_config
from platoon.config import to_toml
from platoon.errors import ConfigError, PlatoonError
from platoon.sim.backends.can_transport import (
    BATCH_DECODER,
    BATCH_ENCODER,
    Frame,
    Run,
    broadcast_key,
    can_key,
    world_key,
)
from platoon.sim.backends.driver import run_rounds
from platoon.sim.config import SimConfig, radio, run_scenario
from platoon.sim.outputs.result import RunResult
from platoon.sim.outputs.step_record import RecordOptions
from platoon.sim.outputs.watch import (
    EVENT_ENCODER,
    RUN_REPUBLISH_S,
    events_key,
    run_key,
    run_settings,
)
from platoon.sim.scene.scenarios import Scenario
from platoon.sim.world.world import World, agent_config
from platoon.v2v.link import bsm_key, vehicle_of
from platoon.v2v.management import pmm_key
from platoon.v2v.messages import generation_us
from platoon.v2v.neighbours import V2vSummary, summarize_v2v
from platoon.v2v.pki import (
    SIMULATOR_CN,
    load_ca,
    load_identity,
    load_vehicle_certs,
    make_platoon_pki,
    write_pki,
)
from platoon.v2v.security import Verifier
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session, tls_files

READY_TIMEOUT_S = 60.0
TICK_TIMEOUT_S = 10.0
# Lockstep: how long the world waits for the management messages the agents say they sent
# before its observer reads them (each agent waits as long: LOCKSTEP_BSM_WAIT_S).
LOCKSTEP_PMM_WAIT_S = 2.0
REPORT_TIMEOUT_S = 10.0
STOP_GRACE_S = 3.0  # for agents to leave on the stop frame before they get SIGTERM


class AgentError(PlatoonError):
    """An agent did not start or stopped answering."""


# -- what the agents send back ------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Command:
    """A drive-by-wire command pair with its rolling counter (both frames carry the same)."""

    throttle: float
    brake_mps2: float
    count: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """An agent's per-cycle heartbeat: its mode (``can_io.MODE_CODES``) and desired accel."""

    mode: int
    a_des_mps2: float
    fault: int = 0


@dataclass(slots=True)
class Answer:
    """One agent's frames of a round, folded: the newest throttle and brake command
    (value, count), and the heartbeats by tick."""

    throttle: tuple[float, int] | None = None
    brake: tuple[float, int] | None = None
    heartbeats: dict[int, Heartbeat] = field(default_factory=dict)
    last: Heartbeat | None = None
    targets: list[tuple[int, int, int, int]] = field(default_factory=list)  # (tick, slots...)
    links: list[tuple[int, LinkReport]] = field(default_factory=list)  # (tick, report)
    pmm_sent: int | None = None  # the platoon protocol: its management messages so far (mod 2^16)
    lane_change: tuple[int, int] | None = None  # ... and (tick, what it asks of its driver)

    def command(self) -> Command | None:
        """The command pair, if both halves of one counter value arrived."""
        thr, brk = self.throttle, self.brake
        if thr is None or brk is None or thr[1] != brk[1]:
            return None
        return Command(thr[0], brk[0], thr[1])


class _Inbox:
    """Frames from the agents, per vehicle (callbacks only append).

    ``wait_for(wanted)`` sleeps until every vehicle in ``wanted`` has sent a batch since the
    last wait: one wake-up of the world per lockstep round, not one per agent."""

    def __init__(self, n: int) -> None:
        self.frames: list[deque[tuple[int, bytes]]] = [deque() for _ in range(n)]
        self._cond = threading.Condition()
        self._fresh: set[int] = set()
        self._wanted: set[int] = set()

    def on_batch(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr).split("/")
        try:
            vid = int(key[4])
            runs = BATCH_DECODER.decode(sample.payload.to_bytes())
        except (ValueError, IndexError, msgspec.DecodeError, msgspec.ValidationError):
            return
        if 0 <= vid < len(self.frames):
            with self._cond:
                for _, frames in runs:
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
        self.received: dict[int, AgentReport] = {}
        self._cond = threading.Condition()

    def on_report(self, sample: zenoh.Sample) -> None:
        try:
            vid = int(str(sample.key_expr).split("/")[3])
            report = REPORT_DECODER.decode(sample.payload.to_bytes())
        except (ValueError, IndexError, msgspec.DecodeError, msgspec.ValidationError):
            return  # not an agent's report (or another version's): not counted
        if report.vehicle != vid or report.run_id != self.run_id:
            return  # another run's agent (same platoon name on a shared network)
        with self._cond:
            self.received[vid] = report
            self._cond.notify_all()

    def wait(self, vehicles: set[int], timeout_s: float) -> None:
        with self._cond:
            self._cond.wait_for(lambda: vehicles <= self.received.keys(), timeout_s)


# -- frames ----------------------------------------------------------------------------------
class _CarFrames:
    """Each car's CAN traffic for a tick, closed by the simulator's clock frame (packers made
    once: this runs for every car and tick, on the lockstep round's critical path)."""

    def __init__(self, codec: Codec) -> None:
        self.speed = codec.packer(can_io.STEERING_REPORT, "SPEED")
        self.accel = codec.packer(can_io.ACCEL, "ACCEL_X")
        self.gnss = codec.packer(can_io.GNSS, "POS_X")
        self.clock = codec.packer(can_io.SIM_CLOCK, "TICK", "TIME_MS")
        # One per value of the ESR's 1-bit rolling count, which toggles every scan.
        none = codec.packer(can_io.RADAR_FIRST, "TRACK_STATUS", "TRACK_ROLLING_COUNT")
        self.no_track = (none(can_io.TRACK_NONE, 0), none(can_io.TRACK_NONE, 1))
        self.track = codec.packer(
            can_io.RADAR_FIRST,
            "TRACK_STATUS",
            "TRACK_RANGE",
            "TRACK_ANGLE",
            "TRACK_RANGE_RATE",
            "TRACK_WIDTH",
            "TRACK_ROLLING_COUNT",
        )
        self.track_full = codec.packer(
            can_io.RADAR_FIRST,
            "TRACK_STATUS",
            "TRACK_RANGE",
            "TRACK_ANGLE",
            "TRACK_RANGE_RATE",
            "TRACK_RANGE_ACCEL",
            "TRACK_WIDTH",
            "TRACK_ROLLING_COUNT",
        )
        self.gyro = codec.packer(can_io.GYRO, "GYRO_YAW")
        # The platoon protocol's: the driver's HMI, and (lockstep) the messages each sent.
        self.driver = codec.packer(
            can_io.DRIVER_REQUEST, "KIND", "WHERE", "LANE_DONE", "BEFORE", "COUNT"
        )
        self.sim_pmm = codec.packer(can_io.SIM_PMM, "TICK", "SENDER", "PMM_SENT")
        # The left and right lines share a layout (0x766/0x768, 0x767/0x769).
        self.lane_a = codec.packer(can_io.LANE_LEFT_A, "LANE_TYPE", "QUALITY", "C0", "C2", "C3")
        self.lane_b = codec.packer(can_io.LANE_LEFT_B, "C1", "VIEW_RANGE")

    def tick(
        self,
        world: World,
        k: int,
        per_car: list[list[Run]],
        t_s: float,
        clocked: bool = True,
        extra: list[list[Frame]] | None = None,
    ) -> None:
        """Tick k's frames of every car, sent at t_s (simulated or wall time), as one run of
        each car's batch; ``clocked`` (lockstep): closed by the clock frame of tick k (a
        real-time car runs on its own clock, and would reject it). ``extra``: more frames per
        car for the tick, before its clock frame."""
        clock = (can_io.SIM_CLOCK, self.clock(k, round(k * world.dt * 1000)))
        radar = world.radar_due(k)
        for i, runs in enumerate(per_car):
            frames: list[Frame] = []
            runs.append((t_s, frames))
            frames.append(
                (can_io.STEERING_REPORT, self.speed(world.meas_v[i] * can_io.KMH_PER_MPS))
            )
            frames.append((can_io.ACCEL, self.accel(world.meas_a[i])))
            frames.append((can_io.GNSS, self.gnss(world.meas_x[i])))
            blind = i > 0 and radar and world.radar_silent(i, k)
            if i > 0 and radar and world.surround is not None:
                self.surroundings(world, i, k, frames, blind)
            elif i > 0 and radar and not blind:
                tr = world.radar(i, k)
                count = (k // world.radar_period) & 1
                data = (
                    self.no_track[count]
                    if tr is None
                    else self.track(
                        can_io.TRACK_UPDATED, tr.range_m, tr.angle_deg, tr.range_rate_mps, 2.0,
                        count,
                    )
                )  # fmt: skip
                frames.append((can_io.RADAR_FIRST, data))
            if extra is not None:
                frames.extend(extra[i])
            if clocked:
                frames.append(clock)

    def surroundings(
        self, world: World, i: int, k: int, frames: list[Frame], blind: bool = False
    ) -> None:
        """A scan of a road with lanes: the gyro, the camera's four lane frames, and all 64
        track slots (a free one as NONE), as the ESR sends them (``blind``: its radar has
        dropped out, no track slot)."""
        sur = world.surround
        assert sur is not None
        count = (k // world.radar_period) & 1
        frames.append((can_io.GYRO, self.gyro(sur.yaw_rate[i])))
        lanes = sur.lanes[i]
        if lanes is not None:
            for line, (fa, fb) in zip(
                lanes, ((can_io.LANE_LEFT_A, can_io.LANE_LEFT_B),
                        (can_io.LANE_RIGHT_A, can_io.LANE_RIGHT_B)), strict=True,
            ):  # fmt: skip
                seen = 1 if line.quality else 0
                frames.append((fa, self.lane_a(seen, line.quality, line.c0, line.c2, line.c3)))
                frames.append((fb, self.lane_b(line.c1, line.view_range_m)))
        if blind:
            return
        by_slot = {tr.slot: tr for tr in sur.tracks[i]}
        for slot in range(can_io.RADAR_TRACKS):
            tr = by_slot.get(slot)
            data = (
                self.no_track[count]
                if tr is None or tr.status == can_io.TRACK_NONE
                else self.track_full(
                    tr.status, tr.range_m, tr.angle_deg, tr.range_rate_mps, tr.range_accel_mps2,
                    2.0, count,
                )
            )  # fmt: skip
            frames.append((can_io.RADAR_FIRST + slot, data))


class _AgentFrames:
    """Reads an agent's frames: commands (throttle, brake, count) and heartbeats (mode, a_des)
    (unpackers made once: this runs on the lockstep round's critical path)."""

    def __init__(self, codec: Codec) -> None:
        self.throttle = codec.unpacker(can_io.THROTTLE_CMD, "EN", "PCMD", "COUNT")
        self.brake = codec.unpacker(can_io.BRAKE_CMD, "EN", "PCMD", "COUNT")
        self.heartbeat = codec.unpacker(can_io.HEARTBEAT, "TICK", "MODE", "A_DES", "FAULT")
        self.target = codec.unpacker(can_io.AGENT_TARGET, "TICK", "TARGET", "NAIVE", "PATH")
        self.link = codec.unpacker(
            can_io.AGENT_LINK,
            "TICK",
            "HEADWAY",
            "DELAY",
            "REASON",
            "EMERGENCY",
            "MOVE",
            "BOUND",
        )
        self.maneuver = codec.unpacker(can_io.AGENT_MANEUVER, "TICK", "PMM_SENT", "LANE_CHANGE")

    def parse(self, frames: deque[tuple[int, bytes]], out: Answer) -> int | None:
        """Fold an agent's frames into ``out``; returns the tick of the last heartbeat seen."""
        tick = None
        while frames:
            fid, data = frames.popleft()
            if fid == can_io.THROTTLE_CMD:
                if (v := self.throttle(data)) is not None and v[0]:
                    out.throttle = (v[1], v[2])
            elif fid == can_io.BRAKE_CMD:
                if (v := self.brake(data)) is not None and v[0]:
                    out.brake = (v[1], v[2])
            elif fid == can_io.AGENT_TARGET and (v := self.target(data)) is not None:
                out.targets.append(v)
            elif fid == can_io.AGENT_MANEUVER and (v := self.maneuver(data)) is not None:
                out.pmm_sent = int(v[1])
                out.lane_change = (int(v[0]), int(v[2]))
            elif fid == can_io.AGENT_LINK and (v := self.link(data)) is not None:
                out.links.append((v[0], LinkReport(v[1], v[2], v[3], bool(v[4]), v[5], v[6])))
            elif fid == can_io.HEARTBEAT and (v := self.heartbeat(data)) is not None:
                t = v[0]
                if t < READY_TICK - 1:
                    out.last = Heartbeat(v[1], v[2], v[3])
                    out.heartbeats[t] = out.last
                    tick = t
        return tick

    def ready(self, frames: deque[tuple[int, bytes]]) -> bool:
        """Whether the frames hold a heartbeat saying READY (the agent waits for the start)."""
        ready = False
        while frames:
            fid, data = frames.popleft()
            if fid == can_io.HEARTBEAT:
                hb = self.heartbeat(data)
                ready = ready or (hb is not None and hb[0] == READY_TICK)
        return ready


# -- the run ---------------------------------------------------------------------------------
class ProcessHost:
    """The agents of a process-backend run (``platoon.sim.backends.driver.Host``): set up in
    ``__init__`` (world, keys, Zenoh, the agents' configurations), then driven by
    ``platoon.sim.backends.driver.run_rounds``: ``start`` spawns them and waits until each is
    ready, every round's frames go out in one message and their answers come back, ``stop``
    ends them and keeps their reports."""

    def __init__(
        self,
        config: SimConfig,
        zenoh_opts: ZenohOptions | None = None,
        realtime: bool = False,
        external_agents: bool = False,
        workdir: Path | None = None,
        certs: Path | None = None,
        agent_command: list[str] | None = None,
        scenario: Scenario | None = None,
        pace: float | None = None,
        record: RecordOptions | None = None,
        on_open: Callable[[str], None] | None = None,
    ) -> None:
        """``record``: where the world's record streams (default: the whole trace back in the
        result, no run folder). ``certs``: a platoon-keys folder to use (vehicles 0..N-1 and
        ``sim``), as a router across hosts requires; by default the run makes its own in
        ``<workdir>/certs``. ``agent_command``: what starts a spawned agent, before its options
        (``agent_argv``); a benchmark's stand-in agent (``benchmarks/floor_agent.py``).
        ``scenario``: one already made from the configuration (default: made here). ``pace``:
        a lockstep run keeps simulated time at most pace x wall time
        (``platoon.sim.backends.pacing``; None: as fast as it goes); a real-time run is paced
        at 1.0. ``on_open(endpoint)``: called first in ``start``, the world's Zenoh session
        open and no agent started yet, with the endpoint the agents connect to
        (``--dashboard`` starts its watcher)."""
        if config.sensors == "ideal":
            raise ConfigError(
                'sensors = "ideal" needs --backend inproc (over CAN every reading is quantised)'
            )
        self.config = config
        self.realtime = realtime
        self.external = external_agents
        self.agent_command = agent_command
        self.on_open = on_open
        self.pace = 1.0 if realtime else pace
        # Lockstep rounds end at a command tick (the agents' 50 Hz): the ticks before it need
        # no answer, so a round's frames travel in one message and its answers in one batch
        # per agent. Real time: every tick.
        self.period = 1 if realtime else agent_config(config, 0).command_period_cycles
        self.dt = config.control.dt_s
        self.bsm_period = bsm_period_cycles(config.v2v.bsm_hz, self.dt)  # (the agents')
        self._hmi_count = 0
        self.scenario = scenario or run_scenario(config)
        self.run_id = secrets.token_hex(8)
        # The run's settings, one record for its recording and its watchers (a dashboard).
        self.settings = run_settings(
            config, self.scenario, "process", realtime, self.pace, self.run_id
        )
        self.world = World(config, self.scenario, record, self.settings)
        self.n = self.world.n
        self.work = Path(workdir or tempfile.mkdtemp(prefix="platoon-run-"))
        self.work.mkdir(parents=True, exist_ok=True)
        self.certs = self._keys(certs)
        self.identity = load_identity(self.certs, SIMULATOR_CN)  # signs the agents' configurations
        self.agent_runs = self._agent_runs()
        self.session = self._open_session(zenoh_opts or ZenohOptions())
        self._declare()
        codec = Codec()
        self.car_frames = _CarFrames(codec)
        self.agent_frames = _AgentFrames(codec)
        self.per_car: list[list[Run]] = [[] for _ in range(self.n)]  # the round's frames
        self.counts = [-1] * self.n  # each car's last command counter taken
        self.procs: dict[int, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self.dead: set[int] = set()
        self.started = False
        self.stopped = False
        self.t_sent_s = 0.0  # the time stamp of the newest frames sent to the cars
        self.epoch_s = 0.0  # the wall clock at tick 0 (real time)
        self._next_settings = 0.0  # when a watcher is told the settings again

    # -- set-up steps ---------------------------------------------------------------------
    def _keys(self, certs: Path | None) -> Path:
        """The platoon's keys: the folder given (it must hold every vehicle's certificate), or
        a fresh platoon made in the work folder."""
        if certs is None:
            certs = self.work / "certs"
            write_pki(certs, make_platoon_pki(self.config.platoon, list(range(self.n))))
            return certs
        missing = sorted(set(range(self.n)) - set(load_vehicle_certs(certs)))
        if missing:
            raise ConfigError(f"--certs {certs}: no certificate for vehicles {missing}")
        return certs

    def _open_session(self, opts: ZenohOptions) -> zenoh.Session:
        """The world's Zenoh session, and ``self.endpoint``, where the agents connect: across
        hosts, the first router of ``--zenoh-connect`` (world and agents are its clients);
        else the world is a peer on loopback, listening on its first ``--zenoh-listen``
        endpoint or a free port."""
        self.mode = opts.mode
        if opts.mode == "client":
            if not opts.connect:
                raise ConfigError("--zenoh-mode client needs --zenoh-connect (a router's endpoint)")
            listen: list[str] = []
            self.endpoint = opts.connect[0]
        else:
            listen = list(opts.listen) or [f"tcp/127.0.0.1:{free_tcp_port()}"]
            self.endpoint = listen[0]
        return open_session(
            ZenohOptions(
                mode=opts.mode,
                connect=opts.connect,
                listen=listen,
                config_file=opts.config_file,
                tls=tls_files(self.certs, SIMULATOR_CN, [*opts.connect, *listen]),
            )
        )

    def _declare(self) -> None:
        """The world's liveliness token, its subscriptions (the agents' frames and reports,
        the BSMs when the run is recorded), the queryable that hands out the agents' run
        configurations, and its publishers (the cars' frames, events and settings)."""
        platoon, session, world = self.config.platoon, self.session, self.world
        self.inbox = _Inbox(self.n)
        self.reports = _Reports(self.run_id)
        self._declared: list[Any] = [
            session.liveliness().declare_token(world_key(platoon)),
            session.declare_subscriber(report_key(platoon, "*"), self.reports.on_report),
            session.declare_subscriber(can_key(platoon, "*", "tx"), self.inbox.on_batch),
            session.declare_queryable(config_key(platoon, "*"), self._on_config_query),
        ]
        # The recording hears the BSMs on the air as any listener of the platoon would: its
        # callback only hands the bytes over; the loop verifies and records them.
        self.bsms: deque[tuple[int, bytes]] = deque()
        # The platoon protocol's messages by sender as they arrived, how many each agent says
        # it sent (its AgentManeuver frames), and how many went to the world's observer.
        self._pmm_lock = threading.Condition()  # (notified as they arrive)
        self.pmm_arrived: list[list[bytes]] = [[] for _ in range(self.n)]
        self.pmm_told = [0] * self.n
        self.pmm_fed = [0] * self.n
        if world.rec.records_mcap:
            world.rec.verifier = Verifier(
                load_ca(self.certs), platoon, list(load_vehicle_certs(self.certs).values()),
                check_signatures=self.config.v2v.sign,
            )  # fmt: skip
            self._declared.append(session.declare_subscriber(bsm_key(platoon, "*"), self._on_bsm))
        if world.protocol:  # the protocol's messages, heard as a listener of the platoon does
            world.watch_maneuvers(Verifier(
                load_ca(self.certs), platoon, list(load_vehicle_certs(self.certs).values()),
                check_signatures=self.config.v2v.sign,
            ))  # fmt: skip
            self._declared.append(session.declare_subscriber(pmm_key(platoon, "*"), self._on_pmm))
        self.broadcast = session.declare_publisher(
            broadcast_key(platoon),
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        # For a watcher (a dashboard): the world's events as they happen, the run's settings.
        self.events_pub = session.declare_publisher(events_key(platoon))
        self.run_pub = session.declare_publisher(run_key(platoon))
        self.settings_json = EVENT_ENCODER.encode(self.settings)
        world.on_event = lambda ev: self.events_pub.put(EVENT_ENCODER.encode(ev))

    def _on_pmm(self, sample: zenoh.Sample) -> None:
        vid = vehicle_of(sample.key_expr)
        if vid is not None and vid < self.n:
            with self._pmm_lock:
                self.pmm_arrived[vid].append(sample.payload.to_bytes())
                self._pmm_lock.notify_all()

    def _on_bsm(self, sample: zenoh.Sample) -> None:
        vid = vehicle_of(sample.key_expr)
        if vid is not None:
            self.bsms.append((vid, sample.payload.to_bytes()))

    def _agent_runs(self) -> list[AgentRunConfig]:
        """Each vehicle's run configuration; also written to the work folder (``--config`` for
        an agent started by hand, and a record of what each agent was told)."""
        v2v = radio(self.config)
        runs = []
        for i in range(self.n):
            run = AgentRunConfig(
                agent=agent_config(self.config, i, self.scenario),
                v2v=v2v,
                seed=self.config.seed,
                run_id=self.run_id,
                lockstep=not self.realtime,
            )
            (self.work / f"agent-{i}.toml").write_bytes(to_toml(run))
            runs.append(run)
        return runs

    def _on_config_query(self, query: zenoh.Query) -> None:
        """An agent asks for its run configuration: it gets it signed for its query's nonce
        (``platoon.agent.runconfig``). A query for no vehicle of this run, or without a nonce,
        gets no answer."""
        try:
            vid = int(str(query.key_expr).rsplit("/", 1)[1])
        except ValueError:
            return
        nonce = nonce_of(str(query.parameters))
        if nonce is None or not 0 <= vid < self.n:
            return
        query.reply(query.key_expr, sign_run_config(self.agent_runs[vid], self.identity, nonce))
        # (a signature per query: the nonce is the agent's; ECDSA P-256 signs in ~50 us)

    def argv(self, vehicle: int, python: bool = True) -> list[str]:
        return agent_argv(
            vehicle, self.endpoint, self.certs, python, self.mode, self.config.platoon,
            self.agent_command, lockstep=not self.realtime,
        )  # fmt: skip

    # -- the driver's questions -----------------------------------------------------------
    def start(self) -> None:
        """Spawn the agents (or print the command lines to start them by hand), and wait
        until every one of them says it is ready."""
        if self.on_open is not None:
            self.on_open(self.endpoint)
        if self.external:
            for i in range(self.n):
                sys.stderr.write("waiting for: " + shlex.join(self.argv(i, python=False)) + "\n")
        else:
            for i in range(self.n):
                log = open(self.work / f"agent-{i}.log", "wb")  # noqa: SIM115 - closed in stop()
                self._logs.append(log)
                argv = [*self.argv(i), "--report", str(self.work / f"agent-{i}.json")]
                self.procs[i] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        self.run_pub.put(self.settings_json)
        self._wait_ready()
        time.sleep(0.5)  # let the agents' V2V subscriptions settle
        self.started = True

    def kill(self, vehicle: int, k: int) -> None:
        """SIGKILL: the agent stops dead (its car's kit times out, ``platoon.sim.car.takeover``)."""
        proc = self.procs.get(vehicle)
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        self.dead.add(vehicle)

    def sensed(self, k: int) -> None:
        """Tick k's frames of every car, stamped with simulated time in lockstep and the wall
        clock's in real time (which reads ``epoch_s`` at tick 0)."""
        if self.realtime:
            self.t_sent_s = time.time()
            if k == 0:
                self.epoch_s = self.t_sent_s
        else:
            self.t_sent_s = k * self.dt
        extra = self._protocol_frames(k) if self.world.protocol else None
        self.car_frames.tick(
            self.world, k, self.per_car, self.t_sent_s, clocked=not self.realtime, extra=extra
        )

    def _hmi(self) -> int:
        self._hmi_count = (self._hmi_count + 1) & 0xFF
        return self._hmi_count

    def _protocol_frames(self, k: int) -> list[list[Frame]]:
        """The platoon protocol's frames of tick k per car: a driver's HMI request due now
        (``World.wishes``), and in lockstep, every BSM period, how many management messages
        each vehicle has sent (its agent waits for them, ``V2VLink.wait_pmm``)."""
        cf = self.car_frames
        out: list[list[Frame]] = [[] for _ in range(self.n)]
        for i, w in self.world.wishes.get(k, ()):
            where = can_io.REQUEST_WHERE.index(w.where)
            kind = can_io.REQUEST_KINDS.index(w.kind)
            out[i].append(
                (can_io.DRIVER_REQUEST, cf.driver(kind, where, 0, w.before or 0, self._hmi()))
            )
        for i in self.world.lanes_done(k):
            out[i].append((can_io.DRIVER_REQUEST, cf.driver(0, 0, 1, 0, self._hmi())))
        if not self.realtime and k % self.bsm_period == 0:
            told = [
                (can_io.SIM_PMM, cf.sim_pmm(k, i, n & 0xFFFF))
                for i, n in enumerate(self.pmm_told) if n
            ]  # fmt: skip
            for frames in out:
                frames.extend(told)
        return out

    def answer(self, ticks: list[int]) -> None:
        """The round's frames go out in one message; the answers come back: in lockstep every
        live agent's heartbeat for the round's last tick, in real time whatever they sent."""
        if time.monotonic() >= self._next_settings:  # a watcher that joined late learns them
            self.run_pub.put(self.settings_json)
            self._next_settings = time.monotonic() + RUN_REPUBLISH_S
        self.broadcast.put(BATCH_ENCODER.encode(self.per_car))
        self.per_car = [[] for _ in range(self.n)]
        t_end = ticks[-1]
        answers = self._drain() if self.realtime else self._collect(t_end)
        self._apply(answers, ticks, t_end)

    def heard(self, k: int) -> None:
        """The BSMs that arrived since the last round (tick k), into the recording. Lockstep
        agents stamp them with simulated time; real-time ones with the wall clock."""
        bsms, world = self.bsms, self.world
        now_s, epoch_s = (time.time(), self.epoch_s) if self.realtime else (k * self.dt, 0.0)
        while bsms:
            sender, raw = bsms.popleft()
            world.heard_bsm(sender, raw, now_s, epoch_s)
        if world.protocol:
            self._heard_pmms()

    def _heard_pmms(self) -> None:
        """The management messages the agents say they sent up to this round, once they have
        all arrived (lockstep: waited for, as the agents wait for them), into the world's
        observer in the order the in-process backend hands them over (generation time, then
        sender); in real time whatever came."""
        new: list[tuple[int, int, bytes]] = []
        with self._pmm_lock:
            if not self.realtime:
                self._pmm_lock.wait_for(
                    lambda: all(
                        i in self.dead or len(self.pmm_arrived[i]) >= self.pmm_told[i]
                        for i in range(self.n)
                    ),
                    LOCKSTEP_PMM_WAIT_S,
                )
            for i in range(self.n):
                got = self.pmm_arrived[i]
                upto = len(got) if self.realtime else min(len(got), self.pmm_told[i])
                for raw in got[self.pmm_fed[i] : upto]:
                    gen = generation_us(raw)
                    new.append((-1 if gen is None else gen, i, raw))
                self.pmm_fed[i] = upto
        for gen_us, i, raw in sorted(new, key=lambda e: (e[0], e[1])):
            if self.realtime:
                self.world.heard_pmm(i, raw, time.time(), self.epoch_s)
            else:
                self.world.heard_pmm(i, raw, gen_us * 1e-6)

    def deliver(self, k: int) -> None:
        """(The agents' BSMs travel between them over Zenoh, not through the world.)"""

    # -- a round's answers ----------------------------------------------------------------
    def _apply(self, answers: list[Answer], ticks: list[int], t_end: int) -> None:
        """Commands into the cars (a new counter value only), heartbeats into the record."""
        world, counts = self.world, self.counts
        for i, ans in enumerate(answers):
            if ans.pmm_sent is not None:  # (mod 2^16 on the bus: the count it stands for)
                told = self.pmm_told[i]
                self.pmm_told[i] = told + ((ans.pmm_sent - told) & 0xFFFF)
        lane = answers[0].lane_change
        if lane is not None:  # (the leader's, before the followers' as in-process)
            world.lane_change(0, lane[0], can_io.LANE_CHANGES[lane[1]])
        for i in range(1, self.n):
            ans = answers[i]
            # Lockstep: each scan's report beside its tick's heartbeat, as the in-process
            # backend records them; real time: as they came.
            targets = {v[0]: v for v in ans.targets}
            links = dict(ans.links)
            if self.realtime:
                for tick, chosen, naive, path in ans.targets:
                    world.perceived(i, tick, chosen, naive, path)
                for tick, rep in ans.links:
                    world.link(i, tick, rep)
                targets.clear()
                links.clear()
            cmd = ans.command()
            if cmd is not None and cmd.count != counts[i]:
                counts[i] = cmd.count
                world.command(i, t_end, cmd.throttle, cmd.brake_mps2)
            for t in ticks:
                if (tg := targets.get(t)) is not None:
                    world.perceived(i, *tg)
                if (got := links.get(t)) is not None:
                    world.link(i, t, got)
                hb = ans.last if self.realtime else ans.heartbeats.get(t)
                if hb is not None:
                    mode = can_io.MODE_NAMES.get(hb.mode, "safe-stop")
                    world.report(i, t, hb.a_des_mps2, mode, hb.fault)
                else:
                    mode = "safe-stop" if i in self.dead else world.modes[i] or "acc"
                    world.report(i, t, 0.0, mode)
                if ans.lane_change is not None and ans.lane_change[0] == t:
                    world.lane_change(i, t, can_io.LANE_CHANGES[ans.lane_change[1]])

    def _drain(self) -> list[Answer]:
        """Real time: whatever the agents sent since the last tick."""
        answers = [Answer() for _ in range(self.n)]
        for i in range(self.n):
            self.agent_frames.parse(self.inbox.frames[i], answers[i])
        return answers

    def _collect(self, k: int) -> list[Answer]:
        """Lockstep: wait for tick k's heartbeat of every live agent."""
        answers = [Answer() for _ in range(self.n)]
        waiting = {i for i in range(self.n) if i not in self.dead}
        deadline = time.monotonic() + TICK_TIMEOUT_S
        next_liveness = time.monotonic() + 0.05
        inbox, parser, world = self.inbox, self.agent_frames, self.world
        inbox.wait_for(set(waiting), 0.05)
        while waiting:
            for i in list(waiting):
                if parser.parse(inbox.frames[i], answers[i]) == k:
                    waiting.discard(i)
            if not waiting:
                break
            if time.monotonic() > next_liveness:  # only when an agent is late: is it there?
                next_liveness = time.monotonic() + 0.05
                for i in list(waiting):
                    proc = self.procs.get(i)
                    if proc is not None and proc.poll() is not None:
                        self.dead.add(i)
                        waiting.discard(i)
                        world.event(k, i, "fault", f"agent {i} exited with {proc.returncode}")
            if time.monotonic() > deadline:
                for i in waiting:
                    self.dead.add(i)
                    world.event(k, i, "fault", f"agent {i} did not answer tick {k}")
                break
            inbox.wait_for(set(waiting), 0.05)
        return answers

    def _wait_ready(self) -> None:
        ready: set[int] = set()
        deadline = time.monotonic() + READY_TIMEOUT_S
        while len(ready) < self.n:
            for i in range(self.n):
                if self.agent_frames.ready(self.inbox.frames[i]):
                    ready.add(i)
                proc = self.procs.get(i)
                if proc is not None and proc.poll() is not None:
                    tail = _tail(self.work / f"agent-{i}.log")
                    raise AgentError(
                        f"agent {i} exited with {proc.returncode} before the start: {tail}"
                    )
            if time.monotonic() > deadline:
                missing = sorted(set(range(self.n)) - ready)
                raise AgentError(f"agents {missing} did not join within {READY_TIMEOUT_S:.0f} s")
            time.sleep(0.01)

    def stop(self) -> None:
        """The end of the run, for every agent (spawned or external): a clock frame with the
        READY tick means "stop" (they leave their safe state and exit); then their reports,
        and the Zenoh session closes. Once: a second call does nothing."""
        if self.stopped:
            return
        self.stopped = True
        if self.realtime:
            # A real-time agent runs as in a car, until it is switched off: a signal for those
            # spawned here; the world's token withdrawn for those on other hosts (their buses
            # fail: they leave through the safe exit and send their reports).
            self._declared.pop(0).undeclare()  # (the world token: declared first)
            grace = time.monotonic()
        else:
            stop = self.car_frames.clock(READY_TICK, 0)
            self.broadcast.put(
                BATCH_ENCODER.encode([[(self.t_sent_s, [(can_io.SIM_CLOCK, stop)])]] * self.n)
            )
            # The stop frame ends a run that began (exit 0); SIGTERM only those still running
            # after a grace period (which then say they were stopped by it), or never started.
            grace = time.monotonic() + (STOP_GRACE_S if self.started else 0.0)
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.0, grace - time.monotonic()))
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in self._logs:
            log.close()
        # Every agent still running publishes its report as it exits (from any host); agents
        # killed by a signal had no time to send one.
        if self.started:
            signalled = {
                i for i, p in self.procs.items() if p.returncode is not None and p.returncode < 0
            }
            self.reports.wait(set(range(1, self.n)) - self.dead - signalled, REPORT_TIMEOUT_S)
        try:
            for decl in self._declared:
                decl.undeclare()
            self.broadcast.undeclare()  # type: ignore[no-untyped-call]
            self.events_pub.undeclare()  # type: ignore[no-untyped-call]
            self.run_pub.undeclare()  # type: ignore[no-untyped-call]
            self.session.close()  # type: ignore[no-untyped-call]
        except zenoh.ZError as exc:
            # The run is over and recorded; a session that will not close must not lose it.
            sys.stderr.write(f"platoon-sim: the Zenoh session did not close cleanly ({exc})\n")

    def result(self, wall_s: float) -> RunResult:
        v2v, timing = _summarize_reports(self.reports.received, self.n)
        rejected = {i: r.inputs_rejected for i, r in self.reports.received.items() if i > 0}
        return self.world.result(v2v, wall_s, timing, rejected)


def run_process(
    config: SimConfig,
    zenoh_opts: ZenohOptions | None = None,
    realtime: bool = False,
    external_agents: bool = False,
    workdir: Path | None = None,
    certs: Path | None = None,
    progress: Callable[[float, float], None] | None = None,
    agent_command: list[str] | None = None,
    scenario: Scenario | None = None,
    pace: float | None = None,
    on_open: Callable[[str], None] | None = None,
    record: RecordOptions | None = None,
) -> RunResult:
    """Run ``config`` with one agent process per car (``ProcessHost``'s arguments).
    ``progress(sim_s, total_s)`` is called every simulated half second."""
    host = ProcessHost(
        config, zenoh_opts, realtime, external_agents, workdir, certs, agent_command, scenario,
        pace, record, on_open,
    )  # fmt: skip
    return run_rounds(host.world, host, progress, host.pace)


def agent_argv(
    vehicle: int,
    endpoint: str,
    certs: Path,
    python: bool = True,
    mode: str = "peer",
    platoon: str = "p1",
    command: list[str] | None = None,
    lockstep: bool = True,
) -> list[str]:
    """The command line of vehicle ``vehicle``'s agent: its id, its keys, the world's Zenoh
    endpoint and its car's bus (this plugin's, with ``lockstep`` for a lockstep run: the bus
    stamps what the agent sends with the simulated time), nothing else (it fetches its run
    configuration from the world, signed). ``python``: through this interpreter, else the
    console script a user types; ``mode``: the world's Zenoh mode, which the agents share;
    ``command``: another program that takes ``platoon-agent``'s options, in place of either."""
    if command is not None:
        head = command
    else:
        head = [sys.executable, "-m", "platoon.agent.main"] if python else ["platoon-agent"]
    argv = [*head, "--id", str(vehicle), "--certs", str(certs), "--zenoh-connect", endpoint,
            "--can", f"platoon-sim:{platoon}/{vehicle}"]  # fmt: skip
    if lockstep:
        argv += ["--bus-kwargs", "lockstep=true"]
    if mode != "peer":
        argv += ["--zenoh-mode", mode]
    if platoon != "p1":
        argv += ["--platoon", platoon]
    return argv


def _tail(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no log)"
    return lines[-1] if lines else "(empty log)"


def _summarize_reports(
    received: dict[int, AgentReport], n: int
) -> tuple[V2vSummary, dict[str, Any]]:
    """The followers' V2V statistics and loop timing, from the reports the agents published
    (a killed agent sends none)."""
    reports = [received[i] for i in range(1, n) if i in received]
    cycles = sum(r.cycles for r in reports)
    misses = sum(r.deadline_misses for r in reports)
    timeouts = sum(r.lockstep_bsm_waits_timed_out for r in reports)
    jitter = LoopJitter.merged([r.loop_jitter_ms for r in reports])
    v2v = summarize_v2v([r.v2v for r in reports], timeouts)
    timing = {
        "deadline_miss_ratio": misses / cycles if cycles and jitter.n else None,
        # Over every agent's cycles together (the platoon's loops, pooled).
        "loop_jitter_ms_p99": jitter.percentile(99),
    }
    return v2v, timing
