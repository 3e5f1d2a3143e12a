"""The in-process backend: every vehicle's agent core stepped in this process, lockstep at the
control rate, by the driver both backends share (``platoon.sim.backends.driver``).

Per control step k (t = k dt), the driver's round of one tick, with the process backend's
numbers:
1. the world records the state and the cars' sensors read it as their CAN bus carries it
   (``platoon.sim.car.sensors``: speed, acceleration, position quantised as the DBC does; a
   radar scan every 50 ms with the predecessor's range and range rate);
2. every vehicle's :class:`~platoon.agent.core.AgentCore` (the agent's own object) polls its
   neighbour table (the radio, then verification), picks its target, runs the controllers,
   and on every 2nd step sends its drive-by-wire commands (50 Hz; quantised as the DBC does);
3. BSMs due at this step are signed and offered to the receivers' radios; with zero latency a
   receiver uses one at step k + 1 (one control step late);
4. the drive-by-wire kit's time-out: a vehicle without a command for 100 ms is handed back to
   its driver, who brakes after a reaction time, and its own AEB acts on its radar
   (``platoon.sim.car.takeover``);
5. the leader's profile and every follower's plant advance to t + dt with the commands held.

A collision (gap <= 0) ends the run at that step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

from platoon.agent.core import AgentCore, LinkReport, build_agent_core
from platoon.agent.perception import LaneLine, RadarTrack
from platoon.sim.backends.driver import run_rounds
from platoon.sim.car import sensors
from platoon.sim.config import SimConfig, radio, run_scenario
from platoon.sim.outputs.result import RunResult
from platoon.sim.outputs.step_record import RecordOptions
from platoon.sim.outputs.watch import run_settings
from platoon.sim.scene.scenarios import Scenario
from platoon.sim.world.world import World, agent_config, listeners
from platoon.v2v.messages import Bsm
from platoon.v2v.neighbours import v2v_summary
from platoon.v2v.pki import Pki, make_platoon_pki
from platoon.v2v.security import Verifier

T = TypeVar("T")


def _exact(x: T) -> T:
    """What an ideal sensor reads: the value itself."""
    return x


def run_inproc(
    config: SimConfig,
    scenario: Scenario | None = None,
    inject: Callable[[float], Sequence[tuple[int, int, bytes]]] | None = None,
    pki: Pki | None = None,
    progress: Callable[[float, float], None] | None = None,
    pace: float | None = None,
    record: RecordOptions | None = None,
) -> RunResult:
    """Run ``config``; ``scenario``: one already made from it, or another (analysis, tests).
    ``progress(sim_s, total_s)`` is called every simulated half second; ``pace``: simulated
    time kept at most pace x wall time (``platoon.sim.backends.pacing``; None: as fast as it
    goes). ``record``: where the record streams (default: the whole trace back in the result,
    no run folder).

    ``inject(t)`` returns extra traffic (receiver, claimed sender, bytes) that arrives at step t
    under the claimed sender's key: an outsider's garbage, forgeries and replays. ``pki`` gives
    the platoon's keys (default: a fresh in-memory CA and a key pair per vehicle)."""
    if scenario is None:
        scenario = run_scenario(config)
    world = World(config, scenario, record, run_settings(config, scenario, "inproc", pace=pace))
    return run_rounds(world, InprocHost(world, inject, pki), progress, pace)


class InprocHost:
    """The agents of an in-process run: each vehicle's :class:`~platoon.agent.core.AgentCore`,
    stepped in this process every tick (``platoon.sim.backends.driver.Host``: rounds of one
    tick), its sensor readings quantised as its CAN bus would carry them, its BSMs signed and
    offered to the radios of the vehicles that listen to it."""

    period = 1

    def __init__(
        self,
        world: World,
        inject: Callable[[float], Sequence[tuple[int, int, bytes]]] | None = None,
        pki: Pki | None = None,
    ) -> None:
        config = world.config
        self.world = world
        self.inject = inject
        n = world.n
        pki = pki or make_platoon_pki(config.platoon, list(range(n)))
        if world.rec.records_mcap:
            # The recording hears every BSM on the air as a listener of the platoon does.
            world.rec.verifier = Verifier(
                pki.ca.cert, config.platoon, [ident.cert for ident in pki.vehicles.values()],
                check_signatures=config.v2v.sign,
            )  # fmt: skip
        self.agents = [make_agent_core(config, i, pki, world.scenario) for i in range(n)]
        self.tables = [core.table for core in self.agents]
        self.listening = listeners(config)
        if world.protocol:  # who listens to whom: the formations' (a free car: to nobody)
            self._route()
        self.dead: set[int] = set()
        self.bsms: list[tuple[int, bytes]] = []  # the round's, signed
        self.pmms: list[tuple[int, bytes]] = []  # ... management messages
        self.bsm_period = self.agents[0].bsm_period_cycles
        if world.protocol:  # the world hears the protocol as a listener of the platoon does
            world.watch_maneuvers(Verifier(
                pki.ca.cert, config.platoon, [ident.cert for ident in pki.vehicles.values()],
                check_signatures=config.v2v.sign,
            ))  # fmt: skip
        self._quantizers(config.sensors == "ideal")

    def _quantizers(self, ideal: bool) -> None:
        """What the cars' buses do to each reading: the DBC's quantisation, or (``sensors =
        "ideal"``) nothing, with a radar scan every step on a single-lane road."""
        q = sensors
        self.speed_q: Callable[[float], float] = q.speed_mps
        self.accel_q: Callable[[float], float] = q.accel_mps2
        self.pos_q: Callable[[float], float] = q.position_m
        self.thr_q: Callable[[float], float] = q.throttle_cmd
        self.brk_q: Callable[[float], float] = q.brake_cmd
        self.ad_q: Callable[[float], float] = q.a_des_report
        self.radar_q: Callable[[RadarTrack | None], RadarTrack | None] = q.radar_track
        self.lane_q: Callable[[LaneLine], LaneLine] = q.lane_line
        self.yaw_q: Callable[[float], float] = q.yaw_rate
        self.link_q: Callable[[LinkReport], LinkReport] = q.link_report
        self.radar_period = self.world.radar_period
        if ideal:
            self.speed_q = self.accel_q = self.pos_q = _exact
            self.thr_q = self.brk_q = self.ad_q = self.yaw_q = _exact
            self.radar_q = self.lane_q = self.link_q = _exact
            if self.world.surround is None:
                self.radar_period = 1

    # -- the driver's questions ----------------------------------------------------------
    def start(self) -> None:
        """(The cores are built: each starts from its first reading, in ``answer``.)"""

    def kill(self, vehicle: int, k: int) -> None:
        """The agent stops dead: no more commands or BSMs; its liveliness token is gone."""
        self.dead.add(vehicle)

    def sensed(self, k: int) -> None:
        """(The cores read the world's readings directly, in ``answer``.)"""

    def answer(self, ticks: list[int]) -> None:
        """Every live agent's cycle at the round's one tick, in vehicle order: its radar,
        camera and gyro if a scan is due, then its step; its answers into the world."""
        (k,) = ticks
        world, dead, sur = self.world, self.dead, self.world.surround
        t = k * world.dt
        meas_v, meas_a, meas_x = world.meas_v, world.meas_a, world.meas_x
        speed_q, accel_q, pos_q = self.speed_q, self.accel_q, self.pos_q
        thr_q, brk_q, ad_q, link_q = self.thr_q, self.brk_q, self.ad_q, self.link_q
        report, command = world.report, world.command
        if k == 0:  # each agent starts from its first reading, as an agent process does
            for i, core in enumerate(self.agents):
                core.start_moving(speed_q(meas_v[i]), 0.0)
        scan = k % self.radar_period == 0
        unsigned: list[tuple[int, AgentCore, Bsm]] = []
        for i, w in world.wishes.get(k, ()):  # a driver's HMI: a request, a lane change done
            self.agents[i].wish(w)
        for i in world.lanes_done(k):
            self.agents[i].lane_changed = True
        bsm_tick = k % self.bsm_period == 0
        for i, core in enumerate(self.agents):
            if dead and i in dead:
                if i > 0:
                    report(i, k, 0.0, "safe-stop")
                continue
            if i > 0 and scan:
                self._scan(core, i, k, t)
            out = core.step(
                k,
                speed_q(meas_v[i]),
                accel_q(meas_a[i]),
                pos_q(meas_x[i]),
                predecessor_present=not dead or core.predecessor not in dead,
            )
            if out.bsm is not None:
                unsigned.append((i, core, out.bsm))
            if out.pmm:
                self.pmms.extend((i, raw) for raw in out.pmm)
            if core.sources_changed:
                core.sources_changed = False
                self._route()
            if i == 0:
                if core.members is not None and bsm_tick:
                    world.lane_change(i, k, core.members.lane_change)
                continue
            if out.send_command:
                command(i, k, thr_q(out.throttle), brk_q(out.brake_mps2))
            if sur is not None and out.targets is not None:
                world.perceived(i, k, *out.targets)
            if out.link is not None:
                world.link(i, k, link_q(out.link))
            report(i, k, ad_q(out.a_des_mps2), out.mode, out.fault)
            if core.members is not None and bsm_tick:  # what it asks of its driver
                world.lane_change(i, k, core.members.lane_change)
        # The step's BSMs are signed together once every car has acted (as each agent signs
        # after its cycle's commands), then verified together by their receivers: OpenSSL's
        # P-256 tables stay in the CPU's cache across the run of signatures and checks (the
        # same messages: nothing in a step reads a signature before its end).
        self.bsms = [(i, core.sign(bsm)) for i, core, bsm in unsigned]

    def _scan(self, core: AgentCore, i: int, k: int, t: float) -> None:
        """Vehicle i's scan at tick k, in the order a car's bus brings it: gyro, camera, radar
        (on a single-lane road, the radar's one track of the predecessor); none from a radar
        that has dropped out."""
        world, radar_q = self.world, self.radar_q
        blind = world.radar_silent(i, k)
        sur = world.surround
        if sur is None:
            if not blind:
                track = radar_q(world.radar(i, k))
                core.on_radar(t, [] if track is None else [track])
            return
        core.on_yaw_rate(self.yaw_q(sur.yaw_rate[i]))
        lanes = sur.lanes[i]
        if lanes is not None:
            core.on_camera(self.lane_q(lanes[0]), self.lane_q(lanes[1]))
        if not blind:
            core.on_radar(t, [radar_q(tr) for tr in sur.tracks[i]])  # type: ignore[misc]

    def _route(self) -> None:
        """Who listens to whom, from every agent's sources now (a formation changed)."""
        out: list[list[int]] = [[] for _ in self.agents]
        for i, core in enumerate(self.agents):
            for sender in core.bsm_sources:
                out[sender].append(i)
        self.listening = out

    def heard(self, k: int) -> None:
        """The recording hears the round's BSMs as they go on the air."""
        world = self.world
        if world.rec.records_bsms:
            t = k * world.dt
            for sender, raw in self.bsms:
                world.heard_bsm(sender, raw, t)

    def deliver(self, k: int) -> None:
        """Every BSM sent at tick k reaches the radios of the vehicles listening to its sender
        (its follower, and those whose look-ahead names it), and with it the injected traffic
        (``inject``); with zero latency a receiver uses one at tick k + 1."""
        t = k * self.world.dt
        tables, listening = self.tables, self.listening
        for sender, raw in self.bsms:
            for receiver in listening[sender]:
                tables[receiver].offer(sender, raw, t)
        self.bsms = []
        if self.pmms:  # every agent hears every other's management messages, as the world does
            agents = self.agents
            for sender, raw in self.pmms:
                self.world.heard_pmm(sender, raw, t)
                for j, core in enumerate(agents):
                    if j != sender and core.pmm is not None:
                        core.pmm.offer(sender, raw, t)
            self.pmms = []
        if self.inject is not None:
            for receiver, sender, raw in self.inject(t):
                tables[receiver].offer(sender, raw, t)

    def stop(self) -> None:
        """(Nothing runs beside the world.)"""

    def result(self, wall_s: float) -> RunResult:
        world, agents = self.world, self.agents
        return world.result(
            v2v_summary(self.tables[1:]),
            wall_s,
            inputs_rejected={i: dict(agents[i].checks.rejected) for i in range(1, world.n)},
        )


def make_agent_core(
    config: SimConfig, vehicle_id: int, pki: Pki, scenario: Scenario | None = None
) -> AgentCore:
    """The agent core of vehicle ``vehicle_id`` for this run (each process-backend agent builds
    the same from the same configuration)."""
    trusted = [ident.cert for ident in pki.vehicles.values()]
    return build_agent_core(
        agent_config(config, vehicle_id, scenario),
        radio(config),
        pki.vehicles[vehicle_id],
        pki.ca.cert,
        trusted,
        config.seed,
    )
