"""In-process simulator: N vehicles on a straight single-lane road, lockstep at the control rate.

Per control step k (t = k dt), the same sequence as the process backend, with the same numbers:
1. the world records the state and the cars' sensors read it as their CAN bus carries it
   (``platoon.sim.car.sensors``: speed, acceleration, position quantised as the DBC does; a radar
   scan every 50 ms with the predecessor's range and range rate);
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

import time
from collections.abc import Callable, Sequence
from typing import TypeVar

from platoon.agent.core import AgentCore, LinkReport, build_agent_core
from platoon.agent.perception import LaneLine, RadarTrack
from platoon.sim.backends.pacing import Pacer
from platoon.sim.car import sensors
from platoon.sim.config import SimConfig, faults, radio
from platoon.sim.outputs.result import RunResult
from platoon.sim.outputs.step_record import RecordOptions
from platoon.sim.scene.scenarios import Scenario, make_scenario
from platoon.sim.world.world import World, agent_config, listeners
from platoon.v2v.messages import Bsm
from platoon.v2v.neighbours import v2v_summary
from platoon.v2v.pki import Pki, make_platoon_pki
from platoon.v2v.security import Verifier

PROGRESS_PERIOD_S = 0.5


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
    time kept at most pace x wall time (``platoon.sim.backends.pacing``; None: as fast as it goes).
    ``record``: where the record streams (default: the whole trace back in the result, no run
    folder).

    ``inject(t)`` returns extra traffic (receiver, claimed sender, bytes) that arrives at step t
    under the claimed sender's key: an outsider's garbage, forgeries and replays. ``pki`` gives
    the platoon's keys (default: a fresh in-memory CA and a key pair per vehicle)."""
    dt = config.control.dt_s
    if scenario is None:
        scenario = make_scenario(
            config.scenario, config.seed, dt, config.leader_profile, config.road
        )
    world = World(config, scenario, record)
    try:
        return _run(world, config, scenario, inject, pki, progress, pace)
    except BaseException:
        world.rec.close()
        world.rec.discard()
        raise


def _run(
    world: World,
    config: SimConfig,
    scenario: Scenario,
    inject: Callable[[float], Sequence[tuple[int, int, bytes]]] | None,
    pki: Pki | None,
    progress: Callable[[float, float], None] | None,
    pace: float | None,
) -> RunResult:
    dt = config.control.dt_s
    n = world.n
    pki = pki or make_platoon_pki(config.platoon, list(range(n)))
    if world.rec.records_mcap:
        # The recording hears every BSM on the air as a listener of the platoon does.
        world.rec.verifier = Verifier(
            pki.ca.cert, config.platoon, [ident.cert for ident in pki.vehicles.values()],
            check_signatures=config.v2v.sign,
        )  # fmt: skip
    listen = world.rec.records_bsms
    agents = [make_agent_core(config, i, pki) for i in range(n)]
    tables = [core.table for core in agents]
    ideal = config.sensors == "ideal"
    speed_q: Callable[[float], float] = sensors.speed_mps
    accel_q: Callable[[float], float] = sensors.accel_mps2
    pos_q: Callable[[float], float] = sensors.position_m
    thr_q: Callable[[float], float] = sensors.throttle_cmd
    brk_q: Callable[[float], float] = sensors.brake_cmd
    ad_q: Callable[[float], float] = sensors.a_des_report
    radar_q: Callable[[RadarTrack | None], RadarTrack | None] = sensors.radar_track
    lane_q: Callable[[LaneLine], LaneLine] = sensors.lane_line
    yaw_q: Callable[[float], float] = sensors.yaw_rate
    link_q: Callable[[LinkReport], LinkReport] = sensors.link_report
    sur = world.surround
    radar_period = world.radar_period
    if ideal:
        speed_q = accel_q = pos_q = thr_q = brk_q = ad_q = _exact
        radar_q = lane_q = yaw_q = link_q = _exact
        if sur is None:
            radar_period = 1
    meas_v, meas_a, meas_x = world.meas_v, world.meas_a, world.meas_x
    listening = listeners(config)
    kill_at = {round(f.t_s / dt): f.vehicle for f in faults(config).kills}
    dead: set[int] = set()
    wall0 = time.perf_counter()
    every = max(1, round(PROGRESS_PERIOD_S / dt))
    total_s = world.steps * dt
    pacer = Pacer(pace)
    report, command, radar = world.report, world.command, world.radar
    for k in range(world.steps + 1):
        if pace is not None:
            pacer.wait(k * dt)
        if progress is not None and k % every == 0:
            progress(k * dt, total_s)
        t = k * dt
        world.sense(k)
        if k == 0:  # each agent starts from its first reading, as an agent process does
            for i, core in enumerate(agents):
                core.start_moving(speed_q(meas_v[i]), 0.0)
        if k in kill_at:
            # The agent stops dead: no more commands or BSMs; its liveliness token is gone.
            dead.add(kill_at[k])
            world.event(k, kill_at[k], "fault", f"kill-agent {kill_at[k]}")
        scan = k % radar_period == 0
        unsigned: list[tuple[int, AgentCore, Bsm]] = []
        for i in range(n):
            if dead and i in dead:
                if i > 0:
                    report(i, k, 0.0, "safe-stop")
                continue
            core = agents[i]
            if i > 0 and scan:
                blind = world.radar_silent(i, k)
                if sur is None:
                    if not blind:
                        track = radar_q(radar(i, k))
                        core.on_radar(t, [] if track is None else [track])
                else:  # in the order a car's bus brings them: gyro, camera, radar
                    core.on_yaw_rate(yaw_q(sur.yaw_rate[i]))
                    lanes = sur.lanes[i]
                    if lanes is not None:
                        core.on_camera(lane_q(lanes[0]), lane_q(lanes[1]))
                    if not blind:
                        core.on_radar(t, [radar_q(tr) for tr in sur.tracks[i]])  # type: ignore[misc]
            out = core.step(
                k,
                speed_q(meas_v[i]),
                accel_q(meas_a[i]),
                pos_q(meas_x[i]),
                predecessor_present=not dead or (i - 1) not in dead,
            )
            if out.bsm is not None:
                unsigned.append((i, core, out.bsm))
            if i == 0:
                continue
            if out.send_command:
                command(i, k, thr_q(out.throttle), brk_q(out.brake_mps2))
            if sur is not None and out.targets is not None:
                world.perceived(i, k, *out.targets)
            if out.link is not None:
                world.link(i, k, link_q(out.link))
            report(i, k, ad_q(out.a_des_mps2), out.mode, out.fault)
        # The step's BSMs are signed together once every car has acted (as each agent signs
        # after its cycle's commands), then verified together by their receivers: OpenSSL's
        # P-256 tables stay in the CPU's cache across the run of signatures and checks (the
        # loop 3-4 % faster than one signature between every two cars' steps); the same
        # messages, nothing in a step reads a signature before its end.
        bsms = [(i, core.sign(bsm)) for i, core, bsm in unsigned]
        if listen:
            for sender, raw in bsms:
                world.heard_bsm(sender, raw, t)
        if world.end_of_step(k):
            break
        # Every BSM sent at this step reaches the radios of the vehicles listening to its
        # sender (its follower, and those whose look-ahead names it).
        for sender, raw in bsms:
            for receiver in listening[sender]:
                tables[receiver].offer(sender, raw, t)
        if inject is not None:
            for receiver, sender, raw in inject(t):
                tables[receiver].offer(sender, raw, t)
        world.advance(k)
    wall = time.perf_counter() - wall0
    world.finish()
    return RunResult(
        config,
        scenario,
        world.trace(),
        world.collision,
        world.events,
        v2v_summary(tables[1:]),
        wall,
        world.k_done,
        world.rec.stats,
        inputs_rejected={i: dict(agents[i].checks.rejected) for i in range(1, n)},
        perception=[] if sur is None else sur.summary(),
        links=world.link_summary(),
        birdseye={} if sur is None else sur.birdseye(),
        figure=world.rec.plot_series(),
        collision_speed_mps=world.collision_speed_mps,
    )


def make_agent_core(config: SimConfig, vehicle_id: int, pki: Pki) -> AgentCore:
    """The agent core of vehicle ``vehicle_id`` for this run (each process-backend agent builds
    the same from the same configuration)."""
    trusted = [ident.cert for ident in pki.vehicles.values()]
    return build_agent_core(
        agent_config(config, vehicle_id),
        radio(config),
        pki.vehicles[vehicle_id],
        pki.ca.cert,
        trusted,
        config.seed,
    )
