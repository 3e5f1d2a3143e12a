"""In-process simulator: N vehicles on a straight single-lane road, lockstep at the control rate.

Per control step k (t = k dt):
1. every follower measures its predecessor from ground truth (ideal perception: range and range
   rate), its own speed and acceleration (the car's sensors), and takes the newest BSM of its
   predecessor that the emulated radio has delivered by t;
2. its :class:`~platoon.agent.longitudinal.LongitudinalController` (the agent's own object)
   computes throttle and brake;
3. vehicles whose BSM is due broadcast their acceleration measured at t; with zero latency a
   receiver uses it at step k + 1 (one control step late);
4. the leader's profile and every follower's plant advance to t + dt with the commands held.

A collision (gap <= 0) ends the run at that step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from platoon.agent.longitudinal import LongitudinalController
from platoon.config import SimConfig
from platoon.sim.plant import Plant
from platoon.sim.scenarios import Scenario, make_scenario
from platoon.v2v.messages import ControlMode
from platoon.v2v.neighbours import BsmSender, ChannelParams, NeighbourTable, v2v_summary
from platoon.v2v.security import Pki, Signer, Verifier, make_platoon_pki

MODE_CODES = {"acc": 0, "cacc": 1, "hold": 2, "leader": 3}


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
    ctls = [LongitudinalController(config.control) for _ in range(1, n)]
    for c in ctls:
        c.upper.start_moving(v_init, 0.0)
    leader.x_m = 0.0
    # The radio: every vehicle signs its BSMs; follower i listens to its predecessor i - 1 over
    # an emulated link (i-1 -> i), and verifies what is delivered, as an agent does.
    v2 = config.v2v
    pki = pki or make_platoon_pki(config.platoon, list(range(n)))
    trusted = [pki.vehicles[i].cert for i in range(n)]
    senders = [
        BsmSender(
            Signer(pki.vehicles[i], signing=v2.sign),
            i,
            config.platoon,
            i,
            length,
            veh.width_m,
            config.seed,
        )
        for i in range(n)
    ]
    chan = ChannelParams(
        latency_s=v2.latency_ms / 1000.0, jitter_s=v2.jitter_ms / 1000.0, loss=v2.loss,
        burst_len=v2.burst_len, bsm_hz=v2.bsm_hz,
    )  # fmt: skip
    tables = [
        NeighbourTable(
            Verifier(pki.ca.cert, config.platoon, trusted, check_signatures=v2.sign),
            i,
            chan,
            config.seed,
        )
        for i in range(n)
    ]
    # The platoon starts formed, in equilibrium, with its radio already running: each follower
    # holds its predecessor's BSM from one step before t = 0.
    for i in range(1, n):
        tables[i].seed_neighbour(i - 1, -dt, 0.0)
    bsm_period = max(1, round(1.0 / (v2.bsm_hz * dt)))
    stale = v2.stale_after_s
    follower_mode: ControlMode = "cacc" if config.control.upper.controller == "cacc" else "acc"
    modes_bsm: list[ControlMode] = ["leader", *([follower_mode] * (n - 1))]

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
    modes = [c.upper.mode for c in ctls]
    collision = False
    cacc_code, acc_code, hold_code = MODE_CODES["cacc"], MODE_CODES["acc"], MODE_CODES["hold"]

    x_prev = [leader.x_m] + [p.x_m for p in plants]
    v_prev = [leader.v_mps] + [p.v_mps for p in plants]
    a_prev = [leader.accel_mps2] + [p.accel_mps2 for p in plants]
    cmd_thr = [0.0] * n
    cmd_brk = [0.0] * n
    k_done = steps
    wall0 = time.perf_counter()
    for k in range(rows):
        t = k * dt
        base = k * n
        X[base] = x_prev[0]
        V[base] = v_prev[0]
        A[base] = a_prev[0]
        M[base] = 3
        for i in range(1, n):
            plant = plants[i - 1]
            ctl = ctls[i - 1]
            x_i = plant.x_m
            v_i = plant.v_mps
            a_i = plant.accel_mps2
            gap = x_prev[i - 1] - x_i - length
            j = base + i
            X[j] = x_i
            V[j] = v_i
            A[j] = a_i
            G[j] = gap
            if gap <= 0.0:
                collision = True
            table = tables[i]
            table.poll(t)
            a_pred = table.fresh_accel(i - 1, t, stale)
            thr, brk = ctl.step(v_i, a_i, gap, v_prev[i - 1] - v_i, a_pred)
            up = ctl.upper
            AD[j] = up.a_des_mps2
            TH[j] = thr
            BR[j] = brk
            M[j] = hold_code if up.holding else (cacc_code if up.mode == "cacc" else acc_code)
            modes_bsm[i] = "cacc" if up.mode == "cacc" else "acc"
            if up.mode != modes[i - 1]:
                events.append(
                    {
                        "t_s": round(t, 4),
                        "vehicle": i,
                        "kind": "mode",
                        "detail": f"{modes[i - 1]} -> {up.mode}",
                    }
                )
                modes[i - 1] = up.mode
            cmd_thr[i] = thr
            cmd_brk[i] = brk
        if collision:
            events.append(
                {"t_s": round(t, 4), "vehicle": -1, "kind": "collision", "detail": "gap <= 0"}
            )
            k_done = k
            break
        if k == steps:
            break
        # Broadcast the BSMs due at this step (state measured at t).
        if k % bsm_period == 0:
            t_us = round(t * 1e6)
            for j in range(n - 1):
                raw = senders[j].make(
                    t_us,
                    x_prev[j],
                    v_prev[j],
                    a_prev[j],
                    AD[base + j],
                    modes_bsm[j],
                    BR[base + j] > 0.0,
                )
                tables[j + 1].offer(j, raw, t)
        if inject is not None:
            for receiver, sender, raw in inject(t):
                tables[receiver].offer(sender, raw, t)
        leader.step(t, dt)
        x_prev[0] = leader.x_m
        v_prev[0] = leader.v_mps
        a_prev[0] = leader.accel_mps2
        for i in range(1, n):
            plant = plants[i - 1]
            plant.step(cmd_thr[i], cmd_brk[i], dt)
            x_prev[i] = plant.x_m
            v_prev[i] = plant.v_mps
            a_prev[i] = plant.accel_mps2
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
