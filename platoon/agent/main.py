"""``platoon-agent --id ID``: one vehicle's agent process.

It sees the world only through its CAN bus (``--can IFACE:CHANNEL``, with ``--bus-kwargs`` for
the interface: ``socketcan:can0`` in a car; without ``--can``, the bus python-can's own
configuration names) and V2V over Zenoh. Each 100 Hz cycle it decodes the car's frames, runs
:class:`~platoon.agent.core.AgentCore`, sends the drive-by-wire commands (50 Hz, incrementing
COUNT), its BSM (10 Hz) and its telemetry ``state`` (20 Hz), and a heartbeat frame that closes
the cycle.

Clocks. In a car (and in a real-time simulation) a fixed-rate loop with absolute deadlines on
the monotonic clock, jitter and overruns measured: it starts once the car's own sensors have
reported (wheel speed and accelerometer; a follower's radar too), heartbeating READY
(``protocol.READY_TICK``) until then, and runs until a signal or a failed bus. A follower
drives ACC on its radar until its predecessor's verified BSM agrees with the radar target,
whenever that comes. Lockstep, which only the simulator's signed run configuration can ask
for: one cycle per clock frame of the simulator's (deterministic), after the predecessor has
appeared, until the simulator's stop frame; outside lockstep a clock frame is rejected.

A sensor silent for longer than its period allows (``AgentConfig.ego_sensor_timeout_s``,
``radar_timeout_s``) is a fault: a controlled stop, reported as a lying sensor's is. On SIGTERM,
SIGINT, a failed bus or an error the agent leaves a safe state (throttle released, controlled
braking, then the hold at standstill) before the bus closes, and writes its report.

Ways out (the exit status; every one but the end of a run says why, in one line on stderr):

    0    the end of a lockstep run (the simulator's stop frame)
    1    a bug: the traceback follows
    2    bad input: its keys, its configuration (a car's may not say what only a simulator
         can: ``car_config_refusal``), the bus (or the world's configuration refused or not
         handed out within ``--join-timeout``)
    3    gave up (lockstep): the predecessor did not appear within ``--predecessor-timeout``,
         or the run had ended before this agent joined it
    4    the CAN bus failed (its interface went down; the simulator's bus: the simulator
         vanished)
    128+N  stopped by signal N (SIGINT 130, SIGTERM 143)
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import msgspec
import zenoh
from cryptography import x509

from platoon.agent import can_io, spacing
from platoon.agent.can_guard import FrameGuard
from platoon.agent.can_io import Codec
from platoon.agent.core import LinkReport, bsm_sources, build_agent_core
from platoon.agent.inputs import Sensors, decode_frame
from platoon.agent.longitudinal import SAFE_STOP_DECEL_MPS2
from platoon.agent.membership import Wish
from platoon.agent.protocol import (
    READY_TICK,
    REPORT_ENCODER,
    SAFE_STOP_TICK,
    TELEMETRY_ENCODER,
    AgentReport,
    AgentRunConfig,
    LoopJitter,
    Telemetry,
    report_key,
    state_key,
)
from platoon.agent.runconfig import fetch_run_config
from platoon.cmdline import Parser, finite, guarded
from platoon.config import load_toml
from platoon.errors import ConfigError, InputError
from platoon.v2v.link import V2VLink
from platoon.v2v.pki import Identity, load_ca, load_identity, load_vehicle_certs
from platoon.v2v.zenoh_io import ZenohOptions, add_zenoh_arguments, open_session, tls_files

TELEMETRY_PERIOD_CYCLES = 5  # 20 Hz
EXIT_GAVE_UP = 3
EXIT_BUS_FAILED = 4
LOCKSTEP_BSM_WAIT_S = 1.0
READY_PERIOD_S = 0.2  # the READY heartbeat's period while the agent waits to start


@dataclass(frozen=True)
class Leave:
    """Why a loop ended: the exit status and the line that says why (None at the end of a
    run, which needs no words)."""

    code: int
    why: str | None = None


END_OF_RUN = Leave(0)


class Stop(threading.Event):
    """Set by SIGTERM or SIGINT (``on_signal`` is their handler); ``signum`` says which."""

    signum: int = signal.SIGTERM

    def on_signal(self, signum: int, _frame: object) -> None:
        self.signum = signum
        self.set()


@dataclass(frozen=True)
class Keys:
    """A car's keys (``--certs``): its own identity, the platoon CA, the platoon's vehicles."""

    identity: Identity
    ca: x509.Certificate
    trusted: list[x509.Certificate]

    @classmethod
    def load(cls, certs: Path, vehicle_id: int) -> Keys:
        return cls(
            load_identity(certs, f"veh-{vehicle_id}"),
            load_ca(certs),
            list(load_vehicle_certs(certs).values()),
        )


class Agent:
    """One car's agent over its bus and radio; ``run`` drives it until it leaves (module
    docstring: the two clocks)."""

    def __init__(
        self,
        run: AgentRunConfig,
        keys: Keys,
        bus: can.BusABC,
        session: zenoh.Session,
        stop: Stop,
        predecessor_timeout_s: float = 30.0,
    ) -> None:
        cfg = run.agent
        self.cfg = cfg
        self.run = run
        self.bus = bus
        self.lockstep = run.lockstep
        self.codec = Codec()
        self.guard = FrameGuard(self.codec, clock_frames=self.lockstep)
        self.core = build_agent_core(cfg, run.v2v, keys.identity, keys.ca, keys.trusted, run.seed)
        table = self.core.table
        self.clock_s = 0.0
        # A BSM's arrival is stamped on the radio's thread: in lockstep with the simulated
        # clock, in real time with the wall clock at that moment: the loop's last cycle time
        # lags it by a cycle, and by as long as the loop is held up, and the screen judges
        # freshness, refills its budget and measures latency by this clock.
        self.link = V2VLink(
            session, cfg.platoon, cfg.vehicle_id, table,
            (lambda: self.clock_s) if self.lockstep else time.time, lockstep=self.lockstep,
        )  # fmt: skip
        self.link.listen_to(bsm_sources(cfg))  # exactly the keys its topology needs
        if self.core.pmm is not None:  # the platoon protocol: its messages, its sources
            self.link.manage(self.core.pmm, everyone=self.lockstep)
        self.pmm_sent = 0
        self.pmm_waits_timed_out = 0
        self.state_pub = session.declare_publisher(state_key(cfg.platoon, cfg.vehicle_id))
        # Telemetry is built only while somebody subscribes to it (a dashboard, a logger): in a
        # lockstep run nobody does, and each message cost an agent 20-30 us of CPU on this VM.
        self._watch = self.state_pub.declare_matching_listener(self._on_watchers)
        # (zenoh 1.10's stub says bool; it returns a MatchingStatus, which is always truthy)
        self.watched = self.state_pub.matching_status.matching  # type: ignore[attr-defined]
        self.sensors = Sensors()
        # The car's own motion sensors, each with the longest silence its period allows (the
        # radar's silence the core judges, from its scans, in every backend); all of them, and
        # a follower's radar, must have reported before the agent drives.
        self.timeouts_s = {
            "wheel-speed": cfg.ego_sensor_timeout_s, "accelerometer": cfg.ego_sensor_timeout_s,
        }  # fmt: skip
        self.start_sensors = (*self.timeouts_s, *(() if self.core.leader else ("radar",)))
        self.count = 0
        self.hb = 0
        self.stop = stop
        self.predecessor_timeout_s = predecessor_timeout_s
        self.bsm_waits_timed_out = 0
        self.cycles = 0
        self.jitter = LoopJitter()
        self.overruns = 0
        self.last_out: Any = None

    def run_loop(self) -> Leave:
        """Drive the car until the agent leaves; a bus that fails ends it (exit 4)."""
        try:
            return self.run_lockstep() if self.lockstep else self.run_realtime()
        except can.CanError as exc:
            return Leave(EXIT_BUS_FAILED, f"the CAN bus failed ({exc}); stopping")

    def decode(self, msg: can.Message) -> int | None:
        """Fold one frame, if it passes the guard, into the sensor state; returns the tick of a
        SimClock frame. The guard judges it at the agent's clock (its last cycle's time)."""
        return decode_frame(self.guard, self.sensors, msg.arbitration_id, bytes(msg.data),
                            self.clock_s)  # fmt: skip

    # -- frames out ---------------------------------------------------------------------------
    def send_commands(self, throttle: float, brake: float) -> None:
        self.count = (self.count + 1) & 0xFF
        c = self.codec
        self.bus.send(
            c.frame(
                can_io.THROTTLE_CMD, {"PCMD": throttle, "CMD_TYPE": 1, "EN": 1, "COUNT": self.count}
            )
        )
        self.bus.send(
            c.frame(can_io.BRAKE_CMD, {"PCMD": brake, "CMD_TYPE": 6, "EN": 1, "COUNT": self.count})
        )

    def heartbeat(self, tick: int, mode: str, a_des: float, fault: int = 0) -> None:
        self.hb = (self.hb + 1) & 0xFF
        self.bus.send(
            self.codec.frame(
                can_io.HEARTBEAT,
                {
                    "COUNTER": self.hb,
                    "MODE": can_io.MODE_CODES.get(mode, 4),
                    "TICK": tick,
                    "A_DES": a_des,
                    "FAULT": fault,
                },
            )
        )

    def report_link(self, tick: int, rep: LinkReport) -> None:
        """What the agent knows of its link and does about it, when that changed."""
        values = {
            "TICK": tick, "HEADWAY": rep.headway_s, "DELAY": rep.delay_s, "REASON": rep.reason,
            "EMERGENCY": int(rep.emergency), "MOVE": rep.move, "BOUND": rep.bound,
        }  # fmt: skip
        self.bus.send(self.codec.frame(can_io.AGENT_LINK, values))

    def report_maneuver(self, tick: int) -> None:
        """The platoon protocol's part of the bus (every BSM period): the management messages
        sent so far, and the lane change asked of the driver (the HMI shows it)."""
        m = self.core.members
        assert m is not None
        values: dict[str, float] = {
            "TICK": tick, "PMM_SENT": self.pmm_sent & 0xFFFF,
            "LANE_CHANGE": can_io.LANE_CHANGES.index(m.lane_change),
        }  # fmt: skip
        self.bus.send(self.codec.frame(can_io.AGENT_MANEUVER, values))

    def _driver(self, requests: list[dict[str, Any]]) -> None:
        """The driver's HMI frames since the last cycle: a maneuver asked for, a lane change
        done."""
        for d in requests:
            kind = can_io.REQUEST_KINDS[int(d["KIND"])]
            if kind:
                where = can_io.REQUEST_WHERE[int(d["WHERE"])]
                before = int(d["BEFORE"]) if where == "before" else None
                self.core.wish(Wish(kind, where, before))  # type: ignore[arg-type]
            if d["LANE_DONE"]:
                self.core.lane_changed = True
        requests.clear()

    def report_targets(self, tick: int, targets: tuple[int, int, int]) -> None:
        """The scan's target slots (chosen, naive window, yaw-rate path), as an ACC module
        reports its target on the bus."""
        none = can_io.NO_SLOT
        c, n, p = (none if v < 0 else v for v in targets)
        self.bus.send(
            self.codec.frame(
                can_io.AGENT_TARGET,
                {"TICK": tick, "TARGET": c, "NAIVE": n, "PATH": p,
                 "LANES": self.core.lanes.source},
            )
        )  # fmt: skip

    def telemetry(self, t: float, out: Any) -> None:
        cfg = self.cfg
        up = cfg.control.upper
        v = self.sensors.v_mps
        gap = out.gap_m
        if gap is not None and not math.isfinite(gap):
            gap = None
        core = self.core
        pred = core.predecessor
        desired = error = headway = age_ms = None
        if pred is not None:
            desired = spacing.desired_gap_m(v, up.headway_s, up.standstill_m)
            if gap is not None:
                error = spacing.spacing_error_m(gap, v, up.headway_s, up.standstill_m)
                headway = spacing.time_headway_s(gap, v, up.standstill_m)
            heard = self.core.table.newest.get(pred)
            if heard is not None:
                age_ms = (t - heard.t_gen_s) * 1000.0
        table = core.table
        sent, lost = table.loss_counts()
        m = core.members
        platoon = part = None
        if m is not None:
            platoon = None if m.formation is None else m.formation.platoon
            part = m.part

        self.state_pub.put(
            TELEMETRY_ENCODER.encode(
                Telemetry(
                    t_s=t, vehicle=cfg.vehicle_id, v_mps=v, a_mps2=self.sensors.a_mps2,
                    x_m=self.sensors.x_m, a_des_mps2=out.a_des_mps2, gap_m=gap,
                    mode=str(out.mode), throttle=out.throttle, brake_mps2=out.brake_mps2,
                    members=sorted(self.link.members()), stamp_ns=time.time_ns(),
                    index=cfg.vehicle_id, headway_s=None if pred is None else up.headway_s,
                    desired_gap_m=desired, spacing_error_m=error, time_headway_s=headway,
                    bsm_age_ms=age_ms, v2v_loss_ratio=lost / sent if sent else None,
                    v2v_rejected=table.rejected_counts(), platoon=platoon, predecessor=pred,
                    maneuver=part, gap_extra_m=core.ctl.upper.gap_extra_m,
                )
            )
        )  # fmt: skip

    def _on_watchers(self, status: zenoh.MatchingStatus) -> None:
        self.watched = status.matching

    # -- one cycle ----------------------------------------------------------------------------
    def cycle(self, k: int, t: float) -> None:
        s = self.sensors
        self.clock_s = t
        s.hand_to(self.core, t)
        v, a = s.v_mps, s.a_mps2
        silent = s.silent(t, self.timeouts_s)
        if silent:
            self.core.checks.silent(silent[0])  # (latched: a controlled stop from now on)
            # A silent sensor's last value is no reading: the ego filter predicts across it.
            if "wheel-speed" in silent:
                v = math.nan
            if "accelerometer" in silent:
                a = math.nan
        core = self.core
        if s.driver:
            self._driver(s.driver)
        pred = core.predecessor
        present = pred is None or pred in self.link.members()
        if self.lockstep and pred is not None and present:
            self._await_bsm(k, pred)
            members = self.link.members()
            for av in core.lookahead:  # the same trace as in-process: wait for these too
                if av.vehicle_id in members:
                    self._await_bsm(k, av.vehicle_id)
            present = pred in self.link.members()
        if self.lockstep and core.pmm is not None:
            self.link.admit(round(t * 1e6))  # the sources' BSMs that came (all are heard)
        bsm_tick = k % core.bsm_period_cycles == 0
        if (
            self.lockstep
            and core.pmm is not None
            and bsm_tick
            and not self.link.wait_pmm(s.pmm_sent, LOCKSTEP_BSM_WAIT_S)
        ):
            self.pmm_waits_timed_out += 1
        out = core.step(k, v, a, s.x_m, t_s=t, predecessor_present=present)
        if out.pmm:
            for raw in out.pmm:
                self.link.publish_pmm(raw)
            self.pmm_sent += len(out.pmm)
        if core.sources_changed:
            core.sources_changed = False
            self.link.follow(core.bsm_sources, round(t * 1e6))
        if core.members is not None and bsm_tick:
            self.report_maneuver(k)
        if out.send_command and not self.core.leader:
            self.send_commands(out.throttle, out.brake_mps2)
        if out.targets is not None:
            self.report_targets(k, out.targets)
        if out.link is not None:
            self.report_link(k, out.link)
        self.heartbeat(k, str(out.mode), out.a_des_mps2, out.fault)
        if out.bsm is not None:  # commands first; then sign (in lockstep: the world goes on)
            self.link.publish(self.core.sign(out.bsm))
        if self.watched and k % TELEMETRY_PERIOD_CYCLES == 0:
            self.telemetry(t, out)
        self.last_out = out
        self.cycles += 1

    def _await_bsm(self, k: int, pred: int) -> None:
        """Lockstep: the predecessor's BSM of its last BSM cycle before k must have arrived
        (that agent sends it just after its heartbeat, and on another path)."""
        period = self.core.bsm_period_cycles
        k_bsm = ((k - 1) // period) * period
        if k_bsm < 0:
            return
        want_us = round(k_bsm * self.cfg.control.dt_s * 1e6)
        if not self.link.wait_seen(pred, want_us, LOCKSTEP_BSM_WAIT_S):
            self.bsm_waits_timed_out += 1

    # -- loops --------------------------------------------------------------------------------
    def _interrupted(self) -> Leave | None:
        """A signal ends the loop (None while none came)."""
        if self.stop.is_set():
            name = signal.Signals(self.stop.signum).name
            at = f" at t = {self.clock_s:.2f} s" if self.cycles else " before the run began"
            return Leave(128 + self.stop.signum, f"stopped by {name}{at}")
        return None

    def _ready(self, next_ready: float) -> float:
        """Heartbeat READY (up, not driving) when it is due; returns when it is due next."""
        now = time.monotonic()
        if now < next_ready:
            return next_ready
        self.heartbeat(READY_TICK, "leader" if self.core.leader else "acc", 0.0)
        return now + READY_PERIOD_S

    def wait_start(self) -> int | Leave:
        """Lockstep: ready once the predecessor (and the look-ahead's vehicles) are present: say
        so (a heartbeat with the READY tick) until the simulator's first clock frame arrives;
        returns its tick, or why it gave up."""
        pred = self.cfg.predecessor
        deadline = time.monotonic() + self.predecessor_timeout_s
        # The look-ahead's vehicles are part of the run too: wait for them as well, so that
        # their first BSMs are heard as in the in-process backend.
        needed = bsm_sources(self.cfg)
        while missing := [v for v in needed if v not in self.link.members()]:
            if (why := self._interrupted()) is not None:
                return why
            if time.monotonic() > deadline:
                who = "predecessor" if missing[0] == pred else "look-ahead vehicle"
                return Leave(
                    EXIT_GAVE_UP,
                    f"vehicle {self.cfg.vehicle_id}'s {who} (vehicle {missing[0]}) did not "
                    f"appear on the platoon's network within {self.predecessor_timeout_s:g} s; "
                    "giving up",
                )
            time.sleep(0.005)
        next_ready = 0.0
        while (why := self._interrupted()) is None:
            next_ready = self._ready(next_ready)
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and (tick := self.decode(msg)) is not None:
                if tick == READY_TICK:  # the stop frame before any tick: nothing to join
                    return Leave(EXIT_GAVE_UP, "the run had ended before this agent joined it")
                return tick
        return why

    def run_lockstep(self) -> Leave:
        first = self.wait_start()
        if isinstance(first, Leave):
            return first
        dt = self.cfg.control.dt_s
        self.core.start_moving(self.sensors.v_mps, first * dt)
        self.cycle(first, first * dt)
        while True:
            msg = self.bus.recv(timeout=0.05)
            if msg is None or self.stop.is_set():
                if (why := self._interrupted()) is not None:
                    return why
                if msg is None:
                    continue
            tick = self.decode(msg)
            if tick == READY_TICK:
                return END_OF_RUN
            if tick is not None:
                self.cycle(tick, tick * dt)

    def wait_sensors(self) -> Leave | None:
        """Real time: heartbeat READY until the car's own sensors have all reported (None), or
        a signal came (why)."""
        next_ready = 0.0
        while not self.sensors.reported(self.start_sensors):
            if (why := self._interrupted()) is not None:
                return why
            next_ready = self._ready(next_ready)
            self.clock_s = time.time()  # (the frames' arrival, on the loop's clock)
            self._drain(first_timeout_s=0.02)
        return None

    def _drain(self, first_timeout_s: float = 0.0) -> None:
        """Decode every frame the bus has (waiting up to ``first_timeout_s`` for the first)."""
        msg = self.bus.recv(timeout=first_timeout_s)
        while msg is not None:
            self.decode(msg)
            msg = self.bus.recv(timeout=0.0)

    def run_realtime(self) -> Leave:
        """The car's loop: a cycle every dt on absolute deadlines, from the moment its sensors
        have reported until a signal (or a failed bus, which ``run_loop`` catches)."""
        if (why := self.wait_sensors()) is not None:
            return why
        dt = self.cfg.control.dt_s
        period_ns = round(dt * 1e9)
        next_ns = time.monotonic_ns()
        k = 0
        self.core.start_moving(self.sensors.v_mps, time.time())
        while True:
            self._drain()
            if (why := self._interrupted()) is not None:
                return why
            self.cycle(k, time.time())
            k += 1
            next_ns += period_ns
            now = time.monotonic_ns()
            if now > next_ns:
                self.overruns += 1
                next_ns = now  # do not try to catch up a burst of missed cycles
                continue
            time.sleep((next_ns - now) / 1e9)
            self.jitter.add((time.monotonic_ns() - next_ns) / 1e6)

    def safe_exit(self) -> None:
        """Throttle released, controlled braking, for 0.5 s of commands, then the bus closes
        (a bus that has failed takes what it still can)."""
        s = self.sensors
        if self.core.leader:
            return
        try:
            for _ in range(5):
                self.send_commands(*self.core.safe_stop(s.v_mps, s.a_mps2))
                self.heartbeat(SAFE_STOP_TICK, "safe-stop", -SAFE_STOP_DECEL_MPS2)
                time.sleep(0.01)
        except can.CanError as exc:
            sys.stderr.write(f"platoon-agent: the safe-stop commands did not go out ({exc})\n")

    def report(self) -> AgentReport:
        return AgentReport(
            vehicle=self.cfg.vehicle_id,
            run_id=self.run.run_id,
            cycles=self.cycles,
            bsm_published=self.link.published,
            bsm_received_raw=self.link.received_raw,
            lockstep_bsm_waits_timed_out=self.bsm_waits_timed_out,
            v2v=self.core.table.stats(),
            deadline_misses=self.overruns,
            loop_jitter_ms_p99=self.jitter.percentile(99),
            loop_jitter_ms=self.jitter,
            inputs_rejected={**self.guard.rejected, **self.core.checks.rejected},
        )


def agent_parser() -> argparse.ArgumentParser:
    p = Parser(prog="platoon-agent", description="One vehicle's CACC agent.")
    p.add_argument("--id", type=int, required=True, help="vehicle id (0 leads)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="TOML",
        help="a run configuration to use instead of the one the world hands out over Zenoh "
        "(signed by the simulator)",
    )
    p.add_argument(
        "--certs",
        type=Path,
        required=True,
        metavar="DIR",
        help="platoon-keys output: ca.pem and this vehicle's veh-<id>.pem/.key",
    )
    p.add_argument(
        "--can",
        default=None,
        metavar="IFACE:CHANNEL",
        help="the car's bus, as python-can names it: socketcan:can0 in a car, "
        "platoon-sim:<platoon>/<id> for a simulator's car (default: the bus python-can's own "
        "configuration names: CAN_INTERFACE/CAN_CHANNEL, ~/.canrc)",
    )
    p.add_argument(
        "--bus-kwargs",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="the interface's own options, as python-can's tools take them "
        "(e.g. host=127.0.0.1 port=29536 for socketcand)",
    )
    p.add_argument("--platoon", default=None, help="platoon name (default p1, or --config's)")
    p.add_argument(
        "--join-timeout",
        type=finite,
        default=60.0,
        metavar="S",
        help="how long to wait for the world's configuration (default 60 s)",
    )
    p.add_argument(
        "--predecessor-timeout",
        type=finite,
        default=30.0,
        metavar="S",
        help="lockstep: how long to wait for the predecessor to appear before giving up "
        "(default 30 s; in a car a follower drives ACC until its predecessor is heard)",
    )
    p.add_argument("--report", type=Path, default=None, help="write a JSON report on exit")
    add_zenoh_arguments(p)
    return p


def load_run_config(path: Path, vehicle_id: int) -> AgentRunConfig:
    run = load_toml(path, AgentRunConfig, "agent config")
    if run.agent.vehicle_id != vehicle_id:
        raise ConfigError(
            f"agent config {path} is for vehicle {run.agent.vehicle_id}, not {vehicle_id}"
        )
    if (why := car_config_refusal(run)) is not None:
        raise ConfigError(f"agent config {path}: {why}")
    return run


def car_config_refusal(run: AgentRunConfig) -> str | None:
    """Why a car's own configuration (``--config``: nobody signed it) may not be run, or None.

    Refused, since only a simulator can say them: ``lockstep`` (it clocks the car), the agent's
    ``formed_start`` (that the platoon starts formed and in equilibrium), ``estimation = "raw"``
    (sensors exact enough to use unfiltered), ``temp_id_seed`` (temporary ids anyone could
    predict: a repeatable run's, never a car's) and the emulated radio's latency, jitter, loss
    and blackouts (a car's radio has its own). No effect in a car, so allowed: ``seed`` and
    ``run_id`` (they name a simulated run). ``baselines`` is allowed: a car may pay for them.
    """
    a, v2 = run.agent, run.v2v
    if run.lockstep:
        return (
            "lockstep = true is the simulator's word (its clock drives the car); "
            "a car runs on its own clock"
        )
    if a.formed_start:
        return (
            "formed_start = true is the simulator's word (the platoon starts formed); "
            "a car never assumes it"
        )
    if a.estimation == "raw":
        return (
            'estimation = "raw" uses the readings unfiltered, which only exact simulated '
            "sensors allow"
        )
    if a.temp_id_seed is not None:
        return (
            "temp_id_seed makes the BSMs' temporary ids predictable (a repeatable simulation's); "
            "a car draws them at random"
        )
    if v2.latency_ms or v2.jitter_ms or v2.loss or v2.blackouts:
        return (
            "[v2v] latency_ms, jitter_ms, loss and blackouts emulate a radio in a simulation; "
            "a car's radio has its own"
        )
    return None


def main(argv: list[str] | None = None) -> int:
    args = agent_parser().parse_args(argv)
    return guarded(lambda: run_agent(args))


def run_agent(args: argparse.Namespace) -> int:
    """The agent's life: its keys, its run configuration (``--config``, else the world's over
    Zenoh), its bus, the loop, then the safe exit and the report. Returns the exit status
    (module docstring); bad input raises ConfigError or InputError (``guarded``: exit 2). The
    session opened is closed on every way out, the bus once it is open."""
    keys = Keys.load(args.certs, args.id)  # first: a car without them has nothing to join with
    run = _own_run_config(args)
    platoon = run.agent.platoon if run is not None else (args.platoon or "p1")
    session = open_session(_zenoh_options(args))
    stop = Stop()
    signal.signal(signal.SIGTERM, stop.on_signal)
    signal.signal(signal.SIGINT, stop.on_signal)
    bus: can.BusABC | None = None
    try:
        if run is None:
            run = fetch_run_config(session, platoon, args.id, keys.ca, args.join_timeout, stop)
        if not stop.is_set():  # (a signal while it waited: no bus to open)
            bus = can_io.open_bus(args.can, **can_io.parse_bus_kwargs(args.bus_kwargs))
    except BaseException:
        session.close()  # type: ignore[no-untyped-call]
        raise
    if bus is None:
        session.close()  # type: ignore[no-untyped-call]
        sys.stderr.write(
            f"platoon-agent: stopped by {signal.Signals(stop.signum).name} before the run began\n"
        )
        return 128 + stop.signum
    return _drive(run, keys, bus, session, stop, args)


def _own_run_config(args: argparse.Namespace) -> AgentRunConfig | None:
    """``--config``'s run configuration (``--platoon`` overriding its platoon), None without
    one: the world hands it out."""
    run = None if args.config is None else load_run_config(args.config, args.id)
    if run is not None and args.platoon is not None and args.platoon != run.agent.platoon:
        run = msgspec.structs.replace(
            run, agent=msgspec.structs.replace(run.agent, platoon=args.platoon)
        )
    return run


def _zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """The session's options from the command line; tls/ endpoints use mutual TLS with this
    vehicle's own certificate (a router's ACL keys on its common name, veh-<id>)."""
    return ZenohOptions(
        mode=args.zenoh_mode,
        connect=list(args.zenoh_connect),
        listen=list(args.zenoh_listen),
        config_file=args.zenoh_config,
        tls=tls_files(args.certs, f"veh-{args.id}", [*args.zenoh_connect, *args.zenoh_listen]),
    )


def _drive(
    run: AgentRunConfig,
    keys: Keys,
    bus: can.BusABC,
    session: zenoh.Session,
    stop: Stop,
    args: argparse.Namespace,
) -> int:
    """Drive the car until the agent leaves; however it leaves, the safe exit and the report,
    then the bus and the session closed. Returns the loop's exit status, 1 for a bug (its
    traceback on stderr: it helps, as bad input's would not)."""
    agent: Agent | None = None
    code = 0
    try:
        agent = Agent(run, keys, bus, session, stop, args.predecessor_timeout)
        leave = agent.run_loop()
        if leave.why is not None:
            sys.stderr.write(f"platoon-agent: {leave.why}\n")
        code = leave.code
    except (ConfigError, InputError):
        raise
    except Exception:
        traceback.print_exc(file=sys.stderr)  # a bug, not bad input: the trace helps
        code = 1
    finally:
        if agent is not None:
            try:
                agent.safe_exit()
            finally:
                _leave_report(agent, session, run.agent.platoon, args.id, args.report)
                agent.link.close()
        with contextlib.suppress(can.CanError, OSError):
            bus.shutdown()
        session.close()  # type: ignore[no-untyped-call]
    return code


def _leave_report(
    agent: Agent, session: zenoh.Session, platoon: str, vehicle_id: int, path: Path | None
) -> None:
    """The agent's report over Zenoh first (a world on another host), then in the file beside
    the log (``--report``); one that cannot go says so on stderr."""
    report = REPORT_ENCODER.encode(agent.report())
    try:
        session.put(
            report_key(platoon, vehicle_id),
            report,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        if path is not None:
            path.write_bytes(report)
    except (OSError, zenoh.ZError) as exc:
        sys.stderr.write(f"platoon-agent: could not leave the report: {exc}\n")


if __name__ == "__main__":
    raise SystemExit(main())
