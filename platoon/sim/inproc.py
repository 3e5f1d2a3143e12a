"""In-process simulator: N vehicles on a straight single-lane road, lockstep at the control rate.

Per control step k (t = k dt), the same sequence as the process backend, with the same numbers:
1. the car's sensors as its CAN bus carries them (``platoon.sim.sensors``: speed, acceleration,
   position quantised as the DBC does; a radar scan every 50 ms with the predecessor's range and
   range rate);
2. every vehicle's :class:`~platoon.agent.core.AgentCore` (the agent's own object) polls its
   neighbour table (emulated radio, then verification), picks its target, runs the controllers,
   and on every 2nd step sends its drive-by-wire commands (50 Hz; quantised as the DBC does);
3. BSMs due at this step are signed and offered to the receivers' radios; with zero latency a
   receiver uses one at step k + 1 (one control step late);
4. the drive-by-wire watchdog: a vehicle without a command for 100 ms brakes to a stop;
5. the leader's profile and every follower's plant advance to t + dt with the commands held.

A collision (gap <= 0) ends the run at that step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from platoon.agent.can_io import MODE_CODES, TRACK_UPDATED
from platoon.agent.core import AgentConfig, AgentCore, RadarTrack
from platoon.config import SimConfig
from platoon.sim import sensors
from platoon.sim.plant import Plant
from platoon.sim.scenarios import Scenario, make_scenario
from platoon.v2v.neighbours import BsmSender, ChannelParams, NeighbourTable, v2v_summary
from platoon.v2v.security import Pki, Signer, Verifier, make_platoon_pki

DBW_WATCHDOG_S = 0.1  # the kit disables after 100 ms without a command (facts.md)
DBW_FALLBACK_DECEL_MPS2 = 3.0  # ... and the car brakes to a stop


@dataclass
class Trace:
    """Per-step, per-vehicle time series (rows: steps, columns: vehicles; vehicle 0 leads)."""

    t_s: np.ndarray
    x_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray
    a_des_mps2: np.ndarray
    throttle: np.ndarray
    brake_mps2: np.ndarray
    gap_m: np.ndarray  # NaN for the leader
    mode: np.ndarray  # MODE_CODES
    length_m: float


@dataclass
class RunResult:
    config: SimConfig
    scenario: Scenario
    trace: Trace
    collision: bool
    events: list[dict[str, object]]
    v2v: dict[str, object]
    wall_s: float
    steps: int
    extra: dict[str, object] = field(default_factory=dict)


def initial_gap_m(config: SimConfig, speed_mps: float) -> float:
    up = config.control.upper
    return up.standstill_m + up.headway_s * speed_mps


def run_inproc(
    config: SimConfig,
    scenario: Scenario | None = None,
    inject: Callable[[float], Sequence[tuple[int, int, bytes]]] | None = None,
    pki: Pki | None = None,
) -> RunResult:
    """Run ``config``; ``scenario`` overrides the named one (for analysis and tests).

    ``inject(t)`` returns extra traffic (receiver, claimed sender, bytes) that arrives at step t
    under the claimed sender's key: an outsider's garbage, forgeries and replays. ``pki`` gives
    the platoon's keys (default: a fresh in-memory CA and a key pair per vehicle)."""
    dt = config.control.dt_s
    if scenario is None:
        scenario = make_scenario(config.scenario, config.seed, dt, config.leader_profile)
    duration = config.duration_s if config.duration_s is not None else scenario.duration_s
    steps = round(duration / dt)
    n = config.vehicles
    veh = config.vehicle
    length = veh.length_m
    leader = scenario.leader
    v_init = scenario.initial_speed_mps
    gap0 = initial_gap_m(config, v_init)
    # Front-bumper positions: vehicle i stands gap0 + length behind vehicle i - 1.
    plants = [Plant(veh, x_m=-(gap0 + length) * i, v_mps=v_init) for i in range(1, n)]
    leader.x_m = 0.0
    pki = pki or make_platoon_pki(config.platoon, list(range(n)))
    agents = [make_agent_core(config, i, pki) for i in range(n)]
    for core in agents:
        core.start_moving(v_init, 0.0)
    tables = [core.table for core in agents]
    ideal = config.sensors == "ideal"
    radar_period = 1 if ideal else max(1, round(sensors.RADAR_PERIOD_S / dt))
    watchdog_steps = round(DBW_WATCHDOG_S / dt)

    rows = steps + 1
    size = rows * n
    X = [0.0] * size
    V = [0.0] * size
    A = [0.0] * size
    AD = [0.0] * size
    TH = [0.0] * size
    BR = [0.0] * size
    G = [float("nan")] * size
    M = [0] * size
    events: list[dict[str, object]] = []
    modes = [core.mode for core in agents]
    collision = False

    x_now = [leader.x_m] + [p.x_m for p in plants]
    v_now = [leader.v_mps] + [p.v_mps for p in plants]
    a_now = [leader.accel_mps2] + [p.accel_mps2 for p in plants]
    cmd_thr = [0.0] * n
    cmd_brk = [0.0] * n
    last_cmd = [0] * n  # step of each vehicle's newest drive-by-wire command
    # The platoon starts formed: each follower holds the command that keeps it in equilibrium.
    for i in range(1, n):
        cmd_thr[i] = plants[i - 1].phi
    k_done = steps
    speed_q: Callable[[float], float] = sensors.speed_mps
    accel_q: Callable[[float], float] = sensors.accel_mps2
    pos_q: Callable[[float], float] = sensors.position_m
    thr_q: Callable[[float], float] = sensors.throttle_cmd
    brk_q: Callable[[float], float] = sensors.brake_cmd
    ad_q: Callable[[float], float] = sensors.a_des_report
    radar: Callable[[float, float], RadarTrack | None] = sensors.radar_track
    if ideal:
        speed_q = accel_q = pos_q = thr_q = brk_q = ad_q = _exact
        radar = _exact_track
    wall0 = time.perf_counter()
    for k in range(rows):
        t = k * dt
        base = k * n
        scan = k % radar_period == 0
        bsms: list[tuple[int, bytes]] = []
        for i in range(n):
            j = base + i
            x_i, v_i, a_i = x_now[i], v_now[i], a_now[i]
            X[j] = x_i
            V[j] = v_i
            A[j] = a_i
            core = agents[i]
            if i > 0:
                gap = x_now[i - 1] - x_i - length
                G[j] = gap
                if gap <= 0.0:
                    collision = True
                if scan:
                    track = radar(gap, v_now[i - 1] - v_i)
                    core.on_radar(t, [] if track is None else [track])
            out = core.step(k, speed_q(v_i), accel_q(a_i), pos_q(x_i))
            if out.bsm is not None:
                bsms.append((i, out.bsm))
            if i == 0:
                M[j] = MODE_CODES["leader"]
                continue
            if out.send_command:
                cmd_thr[i] = thr_q(out.throttle)
                cmd_brk[i] = brk_q(out.brake_mps2)
                last_cmd[i] = k
            elif k - last_cmd[i] > watchdog_steps and k > watchdog_steps:
                cmd_thr[i], cmd_brk[i] = 0.0, DBW_FALLBACK_DECEL_MPS2
            AD[j] = ad_q(out.a_des_mps2)
            TH[j] = cmd_thr[i]
            BR[j] = cmd_brk[i]
            M[j] = MODE_CODES[out.mode]
            if core.mode != modes[i]:
                events.append(
                    {
                        "t_s": round(t, 4),
                        "vehicle": i,
                        "kind": "mode",
                        "detail": f"{modes[i]} -> {core.mode}",
                    }
                )
                modes[i] = core.mode
        if collision:
            events.append(
                {"t_s": round(t, 4), "vehicle": -1, "kind": "collision", "detail": "gap <= 0"}
            )
            k_done = k
            break
        if k == steps:
            break
        # Every BSM sent at this step reaches the radio of the vehicles listening to its sender.
        for sender, raw in bsms:
            if sender + 1 < n:
                tables[sender + 1].offer(sender, raw, t)
        if inject is not None:
            for receiver, sender, raw in inject(t):
                tables[receiver].offer(sender, raw, t)
        leader.step(t, dt)
        x_now[0] = leader.x_m
        v_now[0] = leader.v_mps
        a_now[0] = leader.accel_mps2
        for i in range(1, n):
            plant = plants[i - 1]
            plant.step(cmd_thr[i], cmd_brk[i], dt)
            x_now[i] = plant.x_m
            v_now[i] = plant.v_mps
            a_now[i] = plant.accel_mps2
    wall = time.perf_counter() - wall0
    used = (k_done + 1) * n

    def arr(lst: list[float]) -> np.ndarray:
        return np.asarray(lst[:used], dtype=float).reshape(k_done + 1, n)

    trace = Trace(
        t_s=np.arange(k_done + 1) * dt,
        x_m=arr(X),
        v_mps=arr(V),
        a_mps2=arr(A),
        a_des_mps2=arr(AD),
        throttle=arr(TH),
        brake_mps2=arr(BR),
        gap_m=arr(G),
        mode=np.asarray(M[:used], dtype=np.int8).reshape(k_done + 1, n),
        length_m=length,
    )
    v2v = v2v_summary(tables[1:])
    return RunResult(config, scenario, trace, collision, events, v2v, wall, k_done)


def _exact(x: float) -> float:
    return x


def _exact_track(gap_m: float, range_rate_mps: float) -> RadarTrack:
    return RadarTrack(gap_m, 0.0, range_rate_mps, TRACK_UPDATED)


def make_agent_core(config: SimConfig, vehicle_id: int, pki: Pki) -> AgentCore:
    """The agent core of vehicle ``vehicle_id`` for this run (the process backend's agents build
    the same from the same configuration)."""
    cfg = agent_config(config, vehicle_id)
    v2 = config.v2v
    signer = Signer(pki.vehicles[vehicle_id], signing=v2.sign)
    sender = BsmSender(
        signer, vehicle_id, config.platoon, vehicle_id, cfg.length_m, cfg.width_m, config.seed
    )
    trusted = [ident.cert for ident in pki.vehicles.values()]
    verifier = Verifier(pki.ca.cert, config.platoon, trusted, check_signatures=v2.sign)
    chan = ChannelParams(
        latency_s=v2.latency_ms / 1000.0,
        jitter_s=v2.jitter_ms / 1000.0,
        loss=v2.loss,
        burst_len=v2.burst_len,
        bsm_hz=v2.bsm_hz,
    )
    table = NeighbourTable(verifier, vehicle_id, chan, config.seed)
    return AgentCore(cfg, sender, table)


def agent_config(config: SimConfig, vehicle_id: int) -> AgentConfig:
    return AgentConfig(
        vehicle_id=vehicle_id,
        platoon=config.platoon,
        predecessor=None if vehicle_id == 0 else vehicle_id - 1,
        control=config.control,
        bsm_hz=config.v2v.bsm_hz,
        stale_after_s=config.v2v.stale_after_s,
        length_m=config.vehicle.length_m,
        width_m=config.vehicle.width_m,
    )
