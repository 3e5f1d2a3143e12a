"""``platoon-agent --id ID``: one vehicle's agent process.

It sees the world only through its CAN bus (``--can IFACE:CHANNEL``: ``socketcan:can0`` in a
car, ``platoon-sim:<platoon>/<id>`` in the simulator) and V2V over Zenoh. Each 100 Hz cycle it
decodes the car's frames, runs :class:`~platoon.agent.core.AgentCore`, sends the drive-by-wire
commands (50 Hz, incrementing COUNT), its BSM (10 Hz) and its telemetry ``state`` (20 Hz), and
a heartbeat frame that closes the cycle.

Clocks: ``--lockstep`` follows the simulator's clock frame (one cycle per tick, deterministic);
otherwise a fixed-rate loop with absolute deadlines on the monotonic clock, jitter and overruns
measured. On SIGTERM, SIGINT or an error it leaves a safe state (throttle released, controlled
braking, then the hold at standstill) before the bus closes, and writes its report.

Ways out (the exit status; every one but the end of a run says why, in one line on stderr):

    0    the end of the run (the simulator's stop frame)
    1    a bug: the traceback follows
    2    bad input: its keys, its configuration, the bus (or the world's configuration refused
         or not handed out within ``--join-timeout``)
    3    gave up: the predecessor did not appear within ``--predecessor-timeout``, or the run
         had ended before this agent joined it
    4    the simulator vanished without its stop frame (killed)
    128+N  stopped by signal N (SIGINT 130, SIGTERM 143)
"""

from __future__ import annotations

import argparse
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
EXIT_WORLD_GONE = 4
LOCKSTEP_BSM_WAIT_S = 1.0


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
    def __init__(
        self,
        run: AgentRunConfig,
        keys: Keys,
        bus: can.BusABC,
        session: zenoh.Session,
        lockstep: bool,
        stop: Stop,
        predecessor_timeout_s: float = 30.0,
    ) -> None:
        cfg = run.agent
        self.cfg = cfg
        self.run = run
        self.bus = bus
        self.lockstep = lockstep
        self.codec = Codec()
        self.guard = FrameGuard(self.codec)
        self.core = build_agent_core(cfg, run.v2v, keys.identity, keys.ca, keys.trusted, run.seed)
        table = self.core.table
        self.clock_s = 0.0
        self.link = V2VLink(
            session, cfg.platoon, cfg.vehicle_id, table, lambda: self.clock_s, lockstep=lockstep
        )
        self.link.listen_to(bsm_sources(cfg))  # exactly the keys its topology needs
        self.state_pub = session.declare_publisher(state_key(cfg.platoon, cfg.vehicle_id))
        # Telemetry is built only while somebody subscribes to it (a dashboard, a logger): in a
        # lockstep run nobody does, and each message cost an agent 20-30 us of CPU on this VM.
        self._watch = self.state_pub.declare_matching_listener(self._on_watchers)
        # (zenoh 1.10's stub says bool; it returns a MatchingStatus, which is always truthy)
        self.watched = self.state_pub.matching_status.matching  # type: ignore[attr-defined]
        self.sensors = Sensors()
        self.count = 0
        self.hb = 0
        self.stop = stop
        self.predecessor_timeout_s = predecessor_timeout_s
        self.bsm_waits_timed_out = 0
        self.cycles = 0
        self.jitter = LoopJitter()
        self.overruns = 0
        self.last_out: Any = None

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
            "EMERGENCY": int(rep.emergency), "MOVE": rep.move,
        }  # fmt: skip
        self.bus.send(self.codec.frame(can_io.AGENT_LINK, values))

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
        pred = cfg.predecessor
        desired = error = headway = age_ms = None
        if pred is not None:
            desired = spacing.desired_gap_m(v, up.headway_s, up.standstill_m)
            if gap is not None:
                error = spacing.spacing_error_m(gap, v, up.headway_s, up.standstill_m)
                headway = spacing.time_headway_s(gap, v, up.standstill_m)
            heard = self.core.table.newest.get(pred)
            if heard is not None:
                age_ms = (t - heard.t_gen_s) * 1000.0
        table = self.core.table
        sent, lost = table.loss_counts()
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
                    v2v_rejected=table.rejected_counts(),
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
        pred = self.cfg.predecessor
        present = pred is None or pred in self.link.members()
        if self.lockstep and pred is not None and present:
            self._await_bsm(k, pred)
            members = self.link.members()
            for av in self.cfg.lookahead:  # the same trace as in-process: wait for these too
                if av.vehicle_id in members:
                    self._await_bsm(k, av.vehicle_id)
            present = pred in self.link.members()
        out = self.core.step(k, s.v_mps, s.a_mps2, s.x_m, t_s=t, predecessor_present=present)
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
        """A signal or a vanished world ends the loop (None while neither happened)."""
        if self.stop.is_set():
            name = signal.Signals(self.stop.signum).name
            at = f" at t = {self.clock_s:.2f} s" if self.cycles else " before the run began"
            return Leave(128 + self.stop.signum, f"stopped by {name}{at}")
        if self.world_gone():
            return Leave(EXIT_WORLD_GONE, "the simulator is gone; stopping")
        return None

    def wait_start(self) -> int | Leave:
        """Ready once the predecessor is present: say so (a heartbeat with the READY tick) until
        the first clock frame arrives; returns its tick, or why it gave up."""
        pred = self.cfg.predecessor
        deadline = time.monotonic() + self.predecessor_timeout_s
        # In lockstep the look-ahead's vehicles are part of the run too: wait for them as well,
        # so that their first BSMs are heard as in the in-process backend (in real time a far
        # vehicle that is missing only drops its terms).
        needed = bsm_sources(self.cfg) if self.lockstep else ([] if pred is None else [pred])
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
            if time.monotonic() >= next_ready:
                self.heartbeat(READY_TICK, "leader" if self.core.leader else "cacc", 0.0)
                next_ready = time.monotonic() + 0.2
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

    def run_realtime(self) -> Leave:
        started = self.wait_start()
        if isinstance(started, Leave):
            return started
        dt = self.cfg.control.dt_s
        period_ns = round(dt * 1e9)
        next_ns = time.monotonic_ns()
        k = 0
        self.core.start_moving(self.sensors.v_mps, time.time())
        while True:
            while True:
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    break
                if self.decode(msg) == READY_TICK:
                    return END_OF_RUN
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

    def world_gone(self) -> bool:
        """The simulator vanished without its stop frame (killed): nothing will drive this
        car any more, so leave (through the safe exit) instead of waiting for it forever."""
        return bool(getattr(self.bus, "world_gone", False))

    def safe_exit(self) -> None:
        """Throttle released, controlled braking, for 0.5 s of commands, then the bus closes."""
        s = self.sensors
        if self.core.leader:
            return
        for _ in range(5):
            self.send_commands(*self.core.safe_stop(s.v_mps, s.a_mps2))
            self.heartbeat(SAFE_STOP_TICK, "safe-stop", -SAFE_STOP_DECEL_MPS2)
            time.sleep(0.01)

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
        help="socketcan:can0 in a car; default platoon-sim:<platoon>/<id>",
    )
    p.add_argument("--platoon", default=None, help="platoon name (default p1, or --config's)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the simulator's clock frames (the world's configuration says so itself)",
    )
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
        help="how long to wait for the predecessor to appear before giving up (default 30 s)",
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
    return run


def main(argv: list[str] | None = None) -> int:
    args = agent_parser().parse_args(argv)
    return guarded(lambda: run_agent(args))


def run_agent(args: argparse.Namespace) -> int:
    keys = Keys.load(args.certs, args.id)  # first: a car without them has nothing to join with
    run = None if args.config is None else load_run_config(args.config, args.id)
    if run is not None and args.platoon is not None and args.platoon != run.agent.platoon:
        run = msgspec.structs.replace(
            run, agent=msgspec.structs.replace(run.agent, platoon=args.platoon)
        )
    platoon = run.agent.platoon if run is not None else (args.platoon or "p1")
    zopts = ZenohOptions(
        mode=args.zenoh_mode,
        connect=list(args.zenoh_connect),
        listen=list(args.zenoh_listen),
        config_file=args.zenoh_config,
        # tls/ endpoints: mutual TLS with this vehicle's own certificate (a router's ACL keys on
        # its common name, veh-<id>).
        tls=tls_files(args.certs, f"veh-{args.id}", [*args.zenoh_connect, *args.zenoh_listen]),
    )
    session = open_session(zopts)
    stop = Stop()
    signal.signal(signal.SIGTERM, stop.on_signal)
    signal.signal(signal.SIGINT, stop.on_signal)
    try:
        if run is None:
            run = fetch_run_config(session, platoon, args.id, keys.ca, args.join_timeout, stop)
    except BaseException:
        session.close()  # type: ignore[no-untyped-call]
        raise
    if stop.is_set():
        session.close()  # type: ignore[no-untyped-call]
        sys.stderr.write(
            f"platoon-agent: stopped by {signal.Signals(stop.signum).name} before the run began\n"
        )
        return 128 + stop.signum
    lockstep = args.lockstep or run.lockstep
    spec = args.can or f"platoon-sim:{run.agent.platoon}/{args.id}"
    try:
        iface, _ = can_io.parse_can_spec(spec)
    except ConfigError:
        session.close()  # type: ignore[no-untyped-call]
        raise
    bus_kwargs: dict[str, Any] = {}
    if iface == "platoon-sim":
        bus_kwargs["session"] = session  # the simulator's transport rides on the V2V session
        bus_kwargs["lockstep"] = lockstep
        bus_kwargs["agent_frames"] = False  # (its own: a bus never echoes them anyway)
    try:
        bus = can_io.open_bus(spec, **bus_kwargs)
    except Exception:
        session.close()  # type: ignore[no-untyped-call]
        raise
    agent: Agent | None = None
    code = 0
    try:
        agent = Agent(run, keys, bus, session, lockstep, stop, args.predecessor_timeout)
        leave = agent.run_lockstep() if lockstep else agent.run_realtime()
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
                report = REPORT_ENCODER.encode(agent.report())
                try:  # over Zenoh first (a world on another host), then the file beside the log
                    session.put(
                        report_key(run.agent.platoon, args.id),
                        report,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                    )
                    if args.report is not None:
                        args.report.write_bytes(report)
                except (OSError, zenoh.ZError) as exc:
                    sys.stderr.write(f"platoon-agent: could not leave the report: {exc}\n")
                agent.link.close()
        bus.shutdown()
        session.close()  # type: ignore[no-untyped-call]
    return code


if __name__ == "__main__":
    raise SystemExit(main())
