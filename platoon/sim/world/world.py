"""The simulated world both backends share: plants, the leader's target, the drive-by-wire
kit's time-out (the car then is its driver's and its own AEB's, ``platoon.sim.car.takeover``), what
each car's sensors read, and the per-step record.

The in-process backend hands the sensor readings to agent cores in the same process; the
process backend puts them on each car's CAN bus (``platoon.sim.backends.process``). Either way the
world steps the same physics with the same held commands, so the traces are the same.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any

import msgspec

from platoon.agent.can_io import LINK_BOUNDS, LINK_REASONS, MODE_CODES
from platoon.agent.controller import MOVE_HOLD, MOVE_WIDEN
from platoon.agent.core import AgentConfig, AheadVehicle, LinkReport, lookahead_of
from platoon.agent.membership import Wish
from platoon.agent.perception import RadarTrack
from platoon.agent.plausibility import FAULT_NAMES
from platoon.agent.safety import single_fault_s
from platoon.agent.spacing import desired_gap_m, gap_m, time_to_collision_s
from platoon.agent.stability import held_floor_s
from platoon.sim.car import sensors
from platoon.sim.car.plant import Plant
from platoon.sim.car.takeover import AEB_STAGE_NAMES, Takeover, aeb_brake_mps2
from platoon.sim.car.wake import drag_ratios
from platoon.sim.config import (
    CarModel,
    SimConfig,
    car_model,
    car_models,
    faults,
    managed,
    maneuvers,
    run_duration_s,
)
from platoon.sim.outputs.energy import EnergyMeter
from platoon.sim.outputs.records import Event, HeadwayHeld, LinkSummary, ManeuverRecord
from platoon.sim.outputs.result import RunResult, Trace
from platoon.sim.outputs.run_mcap import RunSettings
from platoon.sim.outputs.step_record import Record, RecordOptions
from platoon.sim.outputs.watch import run_settings
from platoon.sim.scene.profiles import CappedLeader, DrivenLeader, Leader
from platoon.sim.scene.scenarios import Scenario
from platoon.sim.scene.traffic import LaneChange
from platoon.sim.world.maneuvers import ManeuverLog, formation_on_road
from platoon.sim.world.surround import Surroundings
from platoon.v2v.neighbours import V2vSummary
from platoon.v2v.security import Verifier

_LEADER_CODE = MODE_CODES["leader"]
PEAK_BIN_S = 0.5  # the bins of each car's acceleration peaks in the protocol's runs
LANE_CHANGE_S = 4.0  # a driver's lane change when the agent asks for one (traffic's too)


def initial_headways_s(
    config: SimConfig, cars: list[CarModel] | None = None, scenario: Scenario | None = None
) -> list[float]:
    """The platoon starts formed: each follower at the headway its agent will hold behind the
    car ahead (index i: vehicle i's; the leader's is the asked one, unused), the one asked, or
    the safety model's for the braking of the car ahead where that is wider
    (``platoon.agent.safety``, over the run's link latency; held as the agent holds a floor,
    ``held_floor_s``). A run without the floor holds the asked one everywhere."""
    cars = cars or car_models(config, scenario)
    up = config.control.upper
    out = [up.headway_s]
    for ahead, car in itertools.pairwise(cars):
        own = car.control.upper
        h = own.headway_s
        if own.headway_floor:
            b_ahead = ahead.control.upper.decel_max_mps2
            # (in the agent's 10 ms steps of it: ``core.AgentCore._single_fault``)
            latency = math.ceil(config.v2v.latency_ms / 10.0 - 1e-9) * 0.01
            sf = single_fault_s(car.calibration, own, b_ahead, car.vehicle, latency)
            h = max(h, held_floor_s(sf, own.floor_margin))
        out.append(h)
    return out


def lookahead_vehicles(config: SimConfig, vehicle_id: int) -> list[AheadVehicle]:
    """The vehicles beyond the predecessor that vehicle ``vehicle_id`` listens to (vehicle i
    follows i - 1; ``SimConfig.lookahead`` and ``lookahead_topology``)."""
    ahead = list(range(vehicle_id - 1, -1, -1))
    return lookahead_of(ahead, config.lookahead, config.lookahead_topology)


def listeners(config: SimConfig) -> list[list[int]]:
    """For every sender, the vehicles that listen to its BSMs (its follower and the look-ahead
    of those behind)."""
    out: list[list[int]] = [[] for _ in range(config.vehicles)]
    for i in range(1, config.vehicles):
        out[i - 1].append(i)
        for av in lookahead_vehicles(config, i):
            out[av.vehicle_id].append(i)
    return out


def agent_config(
    config: SimConfig, vehicle_id: int, scenario: Scenario | None = None
) -> AgentConfig:
    """Vehicle ``vehicle_id``'s agent configuration for this run; with a ``scenario`` whose
    platoons the agents manage (``Scenario.platoons``, or any run with ``--maneuver``), the
    platoon protocol's part: the platoon it starts in (or none: a free car at its start
    speed)."""
    cfg = _fixed_agent_config(config, vehicle_id, scenario)
    if scenario is None or not managed(config, scenario):
        return cfg
    platoons = scenario.platoons or [list(range(config.vehicles))]
    mine = next((p for p in platoons if vehicle_id in p), None)
    common: dict[str, Any] = {
        "lookahead_r": config.lookahead, "lookahead_topology": config.lookahead_topology,
        "predecessor": None, "lookahead": [],
        "driven": vehicle_id == 0,  # (the world's leader model drives vehicle 0: no plant)
    }  # fmt: skip
    if mine is None:
        v0 = scenario.start.get(vehicle_id, (0.0, scenario.initial_speed_mps))[1]
        return msgspec.structs.replace(
            cfg, membership="free", free_speed_mps=v0, formed_start=False, **common
        )
    return msgspec.structs.replace(
        cfg, membership="formation", formation=mine, formation_id=mine[0], **common
    )


def _fixed_agent_config(
    config: SimConfig, vehicle_id: int, scenario: Scenario | None
) -> AgentConfig:
    car = car_model(config, vehicle_id, scenario)
    return AgentConfig(
        vehicle_id=vehicle_id,
        platoon=config.platoon,
        predecessor=None if vehicle_id == 0 else vehicle_id - 1,
        lookahead=lookahead_vehicles(config, vehicle_id),
        control=car.control,
        calibration=car.calibration,
        bsm_hz=config.v2v.bsm_hz,
        stale_after_s=config.v2v.stale_after_s,
        length_m=car.vehicle.length_m,
        width_m=car.vehicle.width_m,
        vehicle_class=car.vehicle.vehicle_class,
        estimation="raw" if config.sensors == "ideal" else "filtered",
        formed_start=True,
        temp_id_seed=config.seed,  # (repeatable runs)
        baselines=True,  # (platoon.sim.world.surround scores them)
    )


class World:
    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario,
        record: RecordOptions | None = None,
        settings: RunSettings | None = None,
    ) -> None:
        """``record``: where the per-step record streams (default: only the summary's
        accumulators and the trace's temporary chunk files, ``RecordOptions()``);
        ``settings``: the run's, as its recording carries them (default: an in-process
        run's, ``watch.run_settings``)."""
        self.config = config
        self.scenario = scenario
        self.dt = config.control.dt_s
        duration = run_duration_s(config, scenario)
        self.steps = round(duration / self.dt)
        self.n = config.vehicles
        self.cars = car_models(config, scenario)
        self.lengths = [c.vehicle.length_m for c in self.cars]
        self._wake = config.wake
        self.drag_ratio = [1.0] * self.n
        self._ahead_fixed: list[int | None] = [None, *range(self.n - 1)]
        self._grades = [0.0] * self.n
        self._place_cars()
        self._sensors(duration)
        # The record streams in chunks (platoon.sim.outputs.step_record): its lists hold one
        # chunk and a little slack, whatever the run's length; step k of vehicle i is at
        # (k - rec.base) * n + i.
        up = config.control.upper
        self.rec = rec = Record(
            self.n, self.dt, self.lengths, up.headway_s, up.standstill_m,
            record or RecordOptions(), settings or run_settings(config, scenario, "inproc"),
        )  # fmt: skip
        rec.energy = EnergyMeter(
            [c.vehicle for c in self.cars], [c.name or "custom" for c in self.cars], self.dt
        )
        self._X, self._V, self._A, self._AD = rec.X, rec.V, rec.A, rec.AD
        self._GR, self._DR = rec.GR, rec.DR
        self._TH, self._BR, self._G, self._M = rec.TH, rec.BR, rec.G, rec.M
        self._reports()
        self.collision = False
        self.collision_detail = "gap <= 0"
        # The closing speed when the world first sees the bumpers touch (at most a step after
        # the contact): the impact speed.
        self.collision_speed_mps: float | None = None
        self.k_done = self.steps
        self._maneuvers(config, scenario)

    def _maneuvers(self, config: SimConfig, scenario: Scenario) -> None:
        """What the drivers ask for, by the step they ask at, and whether the agents run the
        platoon protocol (``agent_config``); its observer comes with the host's keys
        (``watch_maneuvers``)."""
        self.protocol = managed(config, scenario)
        self.platoons = scenario.platoons or [list(range(self.n))]
        self.wishes: dict[int, list[tuple[int, Wish]]] = {}
        for m in maneuvers(config, scenario):
            w = Wish(m.kind, m.where, m.before)  # type: ignore[arg-type]
            self.wishes.setdefault(round(m.t_s / self.dt), []).append((m.vehicle, w))
        self.maneuver_log: ManeuverLog | None = None
        # The drivers' lane changes the agents asked for: what each is doing ("in"/"out"),
        # and the step at which each ends (the driver says so on the HMI: ``lanes_done``).
        self._lane_asked: dict[int, str] = {}
        self._lane_ends: dict[int, list[int]] = {}

    def lane_change(self, i: int, k: int, what: str | None) -> None:
        """Vehicle i's agent asks its driver, at step k, to change lane ``what``: "out" of
        the platoon's lane (to the lane on its left, else on its right), "in" to it (None: it
        asks nothing now). The driver starts at once, a ``LANE_CHANGE_S`` quintic as the
        traffic's, and says when it is done. On a road without lanes there is none to change
        to: the driver does nothing (the maneuver times out)."""
        if what is None:
            self._lane_asked.pop(i, None)
            return
        sur = self.surround
        if self._lane_asked.get(i) == what or sur is None:
            return
        self._lane_asked[i] = what
        t = k * self.dt
        mover = sur.scene.platoon[i]
        road = sur.scene.spec.road
        lane = mover.target_lane(t)
        to = (
            road.platoon_lane if what == "in" else (lane + 1 if lane + 1 < road.lanes else lane - 1)
        )
        mover.change_lane(LaneChange(t, to, LANE_CHANGE_S))
        self._lane_ends.setdefault(k + round(LANE_CHANGE_S / self.dt), []).append(i)
        self.event(k, i, "maneuver", f"its driver changes lane {what} ({lane} -> {to})")

    def lanes_done(self, k: int) -> list[int]:
        """The vehicles whose drivers finish a lane change at step k (they tell their agents)."""
        done = self._lane_ends.pop(k, [])
        for i in done:
            self.event(k, i, "maneuver", "its driver is in the new lane")
        return done

    def watch_maneuvers(self, verifier: Verifier) -> None:
        """Hear the protocol's messages with ``verifier`` (the platoon CA's, every member
        trusted): ``maneuver`` events and the summary's maneuvers."""
        self.maneuver_log = ManeuverLog(
            verifier, self.platoons,
            lambda t, vehicle, detail: self._emit(Event(t, vehicle, "maneuver", detail)),
            self.rec.pmm,
        )  # fmt: skip

    def heard_pmm(self, sender: int, raw: bytes, now_s: float, epoch_s: float = 0.0) -> None:
        """A management message on the air under ``sender``'s key, heard at ``now_s`` on the
        messages' clock, which read ``epoch_s`` at simulated time 0 (as ``heard_bsm``)."""
        if self.maneuver_log is not None:
            self.maneuver_log.heard(sender, raw, now_s, epoch_s)

    def _place_cars(self) -> None:
        """The leader and the followers' plants, formed at the policy's gap for the start
        speed; each follower holds the pedal that keeps it in equilibrium. The drive-by-wire
        kits' time-out, in steps, and the cars handed back (none yet)."""
        config, scenario, n, cars = self.config, self.scenario, self.n, self.cars
        lead = cars[0]
        if config.leader == "driven":  # one of the platoon's own cars, tracking the profile
            self.leader: Leader = DrivenLeader(
                scenario.leader, lead.vehicle, self.dt, limits=lead.control.upper
            )
        else:  # the profile, as far as the first vehicle's brakes go (what its BSMs say)
            scenario.leader.x_m = 0.0
            self.leader = CappedLeader(scenario.leader, lead.control.upper.decel_max_mps2)
        v_init = self.v_init = scenario.initial_speed_mps
        up = config.control.upper
        heads = self._heads = initial_headways_s(config, cars)
        # Front-bumper positions: vehicle i stands its formed gap (``initial_headways_s``) and
        # the length of vehicle i - 1 behind it (or where the scenario puts it, at its speed).
        self.plants = []
        pitch = [0.0] + [
            desired_gap_m(v_init, heads[i], up.standstill_m) + self.lengths[i - 1]
            for i in range(1, n)
        ]
        uniform = len(set(pitch[1:])) <= 1
        shift, x_prev = 0.0, 0.0  # (uniform: -pitch i exactly, shifted by the starts)
        for i in range(1, n):
            v = v_init
            step = pitch[i]
            if i in scenario.start:
                gap, v = scenario.start[i]
                step = gap + self.lengths[i - 1]
                shift = x_prev - step + pitch[i] * i
            x_prev = -pitch[i] * i + shift if uniform else x_prev - step
            self.plants.append(Plant(cars[i].vehicle, x_m=x_prev, v_mps=v))
        self.leader.x_m = 0.0
        self.x = [self.leader.x_m] + [p.x_m for p in self.plants]
        self.v = [self.leader.v_mps] + [p.v_mps for p in self.plants]
        self.a = [self.leader.accel_mps2] + [p.accel_mps2 for p in self.plants]
        self.cmd_thr = [0.0] * n
        self.cmd_brk = [0.0] * n
        self.last_cmd = [0] * n
        for i in range(1, n):
            self.cmd_thr[i] = self.plants[i - 1].phi
        self.takeover = config.takeover
        self.kit_timeout_steps = round(self.takeover.kit_timeout_s / self.dt)
        self.takeovers: dict[int, Takeover] = {}
        self._tyre_limit = [c.vehicle.max_brake_decel_mps2 for c in cars]

    def _sensors(self, duration_s: float) -> None:
        """Each car's own sensors, what they read at the last sensed step (physical units,
        before the DBC), the radar's scan period and dropouts, and on a road with lanes and
        traffic the surroundings the followers' radar, camera and gyro read."""
        config, n = self.config, self.n
        self.radar_period = max(1, round(sensors.RADAR_PERIOD_S / self.dt))
        noisy = config.sensors == "noisy"
        self.car_sensors = [
            sensors.CarSensors(config.sensor_model, config.seed, i, noisy) for i in range(n)
        ]
        self.meas_v = [0.0] * n
        self.meas_a = [0.0] * n
        self.meas_x = [0.0] * n
        self.radar_dropouts = faults(config).radar_dropouts
        self.surround: Surroundings | None = None
        if self.scenario.scene is not None:
            self.surround = Surroundings(
                self.scenario.scene, n, self.lengths, [c.vehicle.width_m for c in self.cars],
                duration_s,
                config.seed, noisy, config.sensor_model, self.dt,
            )  # fmt: skip

    def _reports(self) -> None:
        """What the agents have reported: modes and faults (for their events), links and the
        headway held (its least, greatest and time integral: the summary's
        ``headway_held_s``); the events so far, and who is told of each as it happens (the
        process backend publishes it on Zenoh)."""
        n, h = self.n, self.config.control.upper.headway_s
        self.events: list[Event] = []
        self.on_event: Callable[[Event], None] | None = None
        self.modes: list[str] = ["leader"] + [""] * (n - 1)
        self.faults = [0] * n
        self._reported: list[str | None] = [None] * n  # each agent's last reported mode
        self._reported_code = [0] * n  # ... and its code
        self.links: list[LinkReport | None] = [None] * n
        self._held = list(self._heads)  # (what each starts at: ``initial_headways_s``)
        self._held_min = list(self._heads)
        self._held_max = list(self._heads)
        self._held_sum = [0.0] * n
        self._held_steps = [0] * n
        self._emergency_steps = [0] * n
        self._widened_steps = [0] * n
        # Each follower's steps under each bound, counted at each change of it (the last one
        # up to the run's end: ``link_summary``), and since when its bound is what it is.
        self._bound_steps = [[0] * len(LINK_BOUNDS) for _ in range(n)]
        self._bound_since = [0] * n
        self._asked = h
        self._bin_steps = max(1, round(PEAK_BIN_S / self.dt))
        self._a_hi: list[list[float]] = []
        self._a_lo: list[list[float]] = []

    # -- sensing and recording ---------------------------------------------------------------
    def sense(self, k: int) -> None:
        """Record the state at step k (before the agents act) and what the sensors read of it;
        flags a collision; the drive-by-wire kit's time-out (no command for 100 ms: the car is
        handed back to its driver, with its own AEB)."""
        n = self.n
        base = (k - self.rec.base) * n
        x, v, a = self.x, self.v, self.a
        meas_v, meas_a, meas_x = self.meas_v, self.meas_a, self.meas_x
        sur = self.surround
        grades = self._grades
        for i, cs in enumerate(self.car_sensors):
            grade = grades[i] = 0.0 if sur is None else self._grade(i)
            meas_v[i], meas_a[i], meas_x[i] = cs.read(k, v[i], a[i], grade, x[i])
        self._X[base : base + n] = x
        self._V[base : base + n] = v
        self._A[base : base + n] = a
        if self.protocol:
            self._bin_peaks(k, a)
        G, lengths = self._G, self.lengths
        ahead = self._in_lane_ahead() if self.protocol and sur is not None else None
        for i in range(1, n):
            # (Maneuvers: the platoon's car ahead in the same lane, whoever it is.)
            there = None if ahead is None else ahead[i]
            j = i - 1 if there is None else there
            gap = G[base + i] = gap_m(x[j], x[i], lengths[j])
            # (On a road with lanes the surroundings judge it: cars in other lanes pass.)
            if gap <= 0.0 and sur is None and not self.collision:
                self.collision = True
                self.collision_speed_mps = v[i] - v[i - 1]
                self.collision_detail = (
                    f"vehicle {i} hit vehicle {i - 1} at {self.collision_speed_mps:.2f} m/s"
                )
        self._M[base] = _LEADER_CODE
        if self._wake and k % self.radar_period == 0:
            self._update_wake(base, ahead)
        self._GR[base : base + n] = grades
        self._DR[base : base + n] = self.drag_ratio
        if sur is not None and k % self.radar_period == 0:
            sur.scan(k, self.x, self.v, self.a)
            if sur.collision and not self.collision:
                self.collision = True
                self.collision_detail = sur.collision_detail
                self.collision_speed_mps = sur.collision_speed_mps
        last, wait = self.last_cmd, self.kit_timeout_steps
        # (min first: one call, where a command came within the time-out for every car)
        if k > wait and n > 1 and min(last[1:]) < k - wait:
            self._kit_timeouts(k)

    def _bin_peaks(self, k: int, a: list[float]) -> None:
        """Each car's highest and lowest acceleration per ``PEAK_BIN_S`` (the protocol's
        runs: each maneuver's string stability is judged over its own time, at the end)."""
        b = k // self._bin_steps
        hi, lo = self._a_hi, self._a_lo
        while len(hi) <= b:
            hi.append(list(a))
            lo.append(list(a))
        h, low = hi[b], lo[b]
        for i, ai in enumerate(a):
            if ai > h[i]:
                h[i] = ai
            elif ai < low[i]:
                low[i] = ai

    def _peaks(self, t0_s: float, t1_s: float, vehicle: int) -> tuple[float, float]:
        """Vehicle's (highest, lowest) acceleration from t0 to t1 (whole bins: up to
        ``PEAK_BIN_S`` more on either side)."""
        b0 = max(0, int(t0_s / PEAK_BIN_S))
        b1 = min(len(self._a_hi) - 1, int(t1_s / PEAK_BIN_S))
        if b1 < b0:
            return 0.0, 0.0
        return (
            max(self._a_hi[b][vehicle] for b in range(b0, b1 + 1)),
            min(self._a_lo[b][vehicle] for b in range(b0, b1 + 1)),
        )

    def _update_wake(self, base: int, ahead: list[int | None] | None) -> None:
        """Every vehicle's drag ratio from this step's gaps (``platoon.sim.car.wake``; the
        platoon's own vehicles, each behind the one ahead of it in its lane), into its plant;
        updated every radar scan (the gaps change little in 50 ms)."""
        n = self.n
        if ahead is None:
            ahead = self._ahead_fixed
        gaps = self._G[base : base + n]
        self.drag_ratio = ratios = drag_ratios(gaps, ahead, self.lengths)
        for i, plant in enumerate(self.plants, 1):
            plant.drag_ratio = ratios[i]

    def _in_lane_ahead(self) -> list[int | None]:
        """For each platoon car, the nearest platoon car ahead of it in its lane (None:
        none), as the surroundings' last scan placed them."""
        sur = self.surround
        assert sur is not None
        lanes, x, n = sur.scene.lanes(), self.x, self.n
        out: list[int | None] = [None] * n
        for i in range(n):
            best = None
            for j in range(n):
                if (
                    j != i
                    and lanes[j] == lanes[i]
                    and x[j] > x[i]
                    and (best is None or x[j] < x[best])
                ):
                    best = j
            out[i] = best
        return out

    def _kit_timeouts(self, k: int) -> None:
        """The kits that time out at step k hand their cars back (a ``takeover`` event); every
        car handed back gets its driver's and its AEB's brake, and no throttle (the driver's
        foot is off the pedal): a ``takeover`` event when the driver brakes, an ``aeb`` event
        (with its ``ttc_s``) at each change of the AEB's stage."""
        last, wait = self.last_cmd, self.kit_timeout_steps
        for i in range(1, self.n):
            if k - last[i] > wait and i not in self.takeovers:
                self.takeovers[i] = Takeover(k, self.takeover, self._tyre_limit[i])
                self.event(
                    k, i, "takeover",
                    f"drive-by-wire timed out ({(k - last[i]) * self.dt * 1e3:.0f} ms without a "
                    "command): the car is its driver's and its AEB's",
                )  # fmt: skip
        scan = k % self.radar_period == 0
        for i, tk in self.takeovers.items():
            if scan:
                ttc = self._aeb_ttc(i)
                if tk.scan(ttc, self.v[i]):
                    what = AEB_STAGE_NAMES[tk.stage]
                    brake = aeb_brake_mps2(tk.stage, self.takeover.aeb, self._tyre_limit[i])
                    ev = self._event(k, i, "aeb", f"{what} ({brake:.1f} m/s^2)" if brake else what)
                    ev.ttc_s = None if math.isinf(ttc) else round(ttc, 4)
                    self._emit(ev)
            since = (k - tk.k0) * self.dt
            brake = tk.brake_mps2(since)
            if not tk.driver_braking and since >= self.takeover.driver.reaction_s:
                tk.driver_braking = True
                self.event(
                    k, i, "takeover", f"the driver brakes, {since:.2f} s after the hand-back"
                )
            self.cmd_thr[i], self.cmd_brk[i] = 0.0, brake

    def _aeb_ttc(self, i: int) -> float:
        """What vehicle i's own AEB radar reads at this step: the time to collision with the
        vehicle truly ahead in its lane within the radar's range (inf: none, or not closing)."""
        sur, rng = self.surround, self.takeover.aeb.range_m
        if sur is None:
            gap, v_ahead = self.gap(i), self.v[i - 1]
        else:
            ahead = sur.ahead[i]
            if ahead is None:
                return math.inf
            gap, v_ahead = ahead
        ttc = time_to_collision_s(gap, self.v[i], v_ahead) if gap <= rng else None
        return math.inf if ttc is None else ttc

    def _grade(self, i: int) -> float:
        """The road's grade under vehicle i (rad; the accelerometer reads g sin of it)."""
        return 0.0 if self.surround is None else math.atan(self.surround.road.grade(self.x[i]))

    def gap(self, i: int) -> float:
        return gap_m(self.x[i - 1], self.x[i], self.lengths[i - 1])

    def radar_due(self, k: int) -> bool:
        return k % self.radar_period == 0

    def radar_silent(self, i: int, k: int) -> bool:
        """Whether vehicle i's radar has dropped out at step k (``--fault radar-dropout``)."""
        if not self.radar_dropouts:  # (the usual run: no generator per car and scan)
            return False
        t = k * self.dt
        return any(d.silent(i, t) for d in self.radar_dropouts)

    def radar(self, i: int, k: int) -> RadarTrack | None:
        """Vehicle i's radar scan at step k (physical units, before the DBC's quantisation)."""
        return self.car_sensors[i].radar(k, self.gap(i), self.v[i - 1] - self.v[i])

    def perceived(self, i: int, k: int, chosen: int, naive: int, path: int) -> None:
        """Vehicle i's agent reported the target slots it chose for its scan at tick k (and
        its baselines'): scored against the truth; a change of target is a ``target`` event."""
        if self.surround is None:
            return
        switch = self.surround.report(i, k, chosen, naive, path)
        if switch is not None:
            event = self._event(k, i, "target", switch.detail)
            event.latency_s = switch.latency_s
            self._emit(event)
            if switch.latency_s is None:  # maybe before the truth changed: its latency then
                self.surround.early_switch(i, switch.t_s, event)

    def command(self, i: int, k: int, throttle: float, brake_mps2: float) -> None:
        """A drive-by-wire command arrived (already as the DBC carries it). A kit that has
        timed out stays disabled (re-enabling it is the driver's act): the command is ignored."""
        if i in self.takeovers:
            return
        self.cmd_thr[i] = throttle
        self.cmd_brk[i] = brake_mps2
        self.last_cmd[i] = k

    def link(self, i: int, k: int, rep: LinkReport) -> None:
        """Vehicle i's agent reported a change of its link at step k (before its heartbeat):
        ``headway`` events when the headway it holds starts to widen or to narrow, and when it
        holds still again; ``emergency`` events when its TTC layer takes over and gives back."""
        prev = self.links[i]
        self.links[i] = rep
        if prev is not None and prev.bound != rep.bound and prev.bound < len(LINK_BOUNDS):
            self._bound_steps[i][prev.bound] += k - self._bound_since[i]
            self._bound_since[i] = k
        h = rep.headway_s
        self._held[i] = h
        self._held_min[i] = min(self._held_min[i], h)
        self._held_max[i] = max(self._held_max[i], h)
        why = LINK_REASONS[rep.reason] if rep.reason < len(LINK_REASONS) else str(rep.reason)
        move = rep.move
        if move != (MOVE_HOLD if prev is None else prev.move):
            if move == MOVE_HOLD:
                self.event(k, i, "headway", f"holding {h:.3f} s ({why})")
            else:
                what = "widening" if move == MOVE_WIDEN else "narrowing"
                self.event(
                    k, i, "headway",
                    f"{what} from {h:.3f} s ({why}, measured delay {rep.delay_s:.2f} s)",
                )  # fmt: skip
        if rep.emergency != (prev is not None and prev.emergency):
            self.event(k, i, "emergency", "TTC braking" if rep.emergency else "TTC braking over")

    def link_summary(self) -> list[LinkSummary]:
        """Per follower: the headway it held (least, mean, greatest), and for how long it was
        widened and how long its TTC layer acted."""
        out: list[LinkSummary] = []
        for i in range(1, self.n):
            steps = self._held_steps[i]
            held = HeadwayHeld(
                min=self._held_min[i],
                mean=self._held_sum[i] / steps if steps else self._held[i],
                max=self._held_max[i],
            )
            bounds = list(self._bound_steps[i])
            lk = self.links[i]
            if lk is not None and lk.bound < len(bounds):
                bounds[lk.bound] += self.k_done + 1 - self._bound_since[i]
            out.append(LinkSummary(
                vehicle=i,
                headway_held_s=held,
                widened_s=round(self._widened_steps[i] * self.dt, 4),
                emergency_s=round(self._emergency_steps[i] * self.dt, 4),
                bound=LINK_BOUNDS[max(range(len(bounds)), key=bounds.__getitem__)],
                bound_s={
                    name: round(steps * self.dt, 4)
                    for name, steps in zip(LINK_BOUNDS, bounds, strict=True) if steps
                },
            ))  # fmt: skip
        return out

    def report(self, i: int, k: int, a_des_mps2: float, mode: str, fault: int = 0) -> None:
        """What vehicle i's agent reported for step k (its heartbeat): record, mode events,
        and a ``fault`` event when its agent latches a sensor fault (``fault``: its code)."""
        self._held_sum[i] += self._held[i]
        self._held_steps[i] += 1
        lk = self.links[i]
        if lk is not None:
            if lk.headway_s > self._asked + 5e-4:
                self._widened_steps[i] += 1
            if lk.emergency:
                self._emergency_steps[i] += 1
        if fault != self.faults[i]:
            self.faults[i] = fault
            if fault:
                name = FAULT_NAMES.get(fault, f"fault {fault}")
                if name.endswith("-silent"):
                    detail = f"{name.removesuffix('-silent')}: silent, controlled stop"
                else:
                    detail = f"{name}: persistently implausible, controlled stop"
                self.event(k, i, "fault", detail)
        j = (k - self.rec.base) * self.n + i
        self._AD[j] = a_des_mps2
        if mode == self._reported[i]:  # the same as its last report: the same code, no event
            self._M[j] = self._reported_code[i]
            return
        code = MODE_CODES.get(mode, MODE_CODES["safe-stop"])
        self._M[j] = code
        self._reported[i], self._reported_code[i] = mode, code
        base_mode = "acc" if mode == "hold" else mode
        if base_mode != self.modes[i] and mode != "hold":
            if self.modes[i]:
                ev = self._event(k, i, "mode", f"{self.modes[i]} -> {base_mode}")
                if lk is not None and lk.reason < len(LINK_REASONS):
                    ev.reason = LINK_REASONS[lk.reason]
                self._emit(ev)
            self.modes[i] = base_mode

    def event(self, k: int, vehicle: int, kind: str, detail: str) -> None:
        self._emit(self._event(k, vehicle, kind, detail))

    def _event(self, k: int, vehicle: int, kind: str, detail: str) -> Event:
        """An event at step k (its time to 0.1 ms), without the fields only some kinds carry."""
        return Event(round(k * self.dt, 4), vehicle, kind, detail)

    def _emit(self, ev: Event) -> None:
        """An event into the run's list, its recording and whoever watches (the dashboard)."""
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(ev)
        self.rec.event(ev)

    def heard_bsm(self, sender: int, raw: bytes, now_s: float, epoch_s: float = 0.0) -> None:
        """A BSM on the air under ``sender``'s key, heard at ``now_s`` on the BSMs' clock, which
        read ``epoch_s`` at simulated time 0 (the recording's listener: ``Record.bsm``)."""
        self.rec.bsm(sender, raw, now_s, epoch_s)

    def end_of_step(self, k: int) -> bool:
        """True when the run ends at step k: a collision (recorded as an event) or the end."""
        if self.collision:
            self.event(k, -1, "collision", self.collision_detail)
            self.k_done = k
            self._record_commands(k)
            return True
        if k == self.steps:
            self._record_commands(k)
            return True
        self.rec.commit(k)  # every step before k is whole: its chunk can go
        return False

    def _record_commands(self, k: int) -> None:
        """The commands the cars hold over step k (what the actuators get)."""
        n = self.n
        base = (k - self.rec.base) * n
        self._TH[base + 1 : base + n] = self.cmd_thr[1:]
        self._BR[base + 1 : base + n] = self.cmd_brk[1:]

    # -- time ---------------------------------------------------------------------------------
    def advance(self, k: int) -> None:
        self._record_commands(k)
        dt = self.dt
        t = k * dt
        lead = self.leader
        lead.step(t, dt)
        x, v, a = self.x, self.v, self.a
        x[0], v[0], a[0] = lead.x_m, lead.v_mps, lead.accel_mps2
        road = None if self.surround is None else self.surround.road
        thr, brk = self.cmd_thr, self.cmd_brk
        for i, plant in enumerate(self.plants, 1):
            # A road's grade, rise over run, as the plant's angle (on the flat: none).
            grade = 0.0 if road is None else math.atan(road.grade(x[i]))
            plant.step(thr[i], brk[i], dt, grade)
            x[i], v[i], a[i] = plant.x_m, plant.v_mps, plant.accel_mps2

    def finish(self) -> None:
        """The run is over (at ``k_done``): the record's last chunk, and its files closed."""
        self.rec.finish(self.k_done)

    def result(
        self,
        v2v: V2vSummary,
        wall_s: float,
        timing: dict[str, float | None] | None = None,
        inputs_rejected: dict[int, dict[str, int]] | None = None,
    ) -> RunResult:
        """The run's result, after the last round: the world's own parts (trace, collision,
        events, the record's statistics, perception, links) with the host's (V2V, timing, the
        input the agents rejected)."""
        sur = self.surround
        records: list[ManeuverRecord] = []
        platoons = [list(range(self.n))]
        on_road = None
        if self.maneuver_log is not None:
            self.maneuver_log.stability(self._peaks)
            records, platoons = self.maneuver_log.summary()
            if sur is not None:
                on_road = formation_on_road(platoons, self._in_lane_ahead())
        return RunResult(
            self.config, self.scenario, self.trace(), self.collision, self.events, v2v, wall_s,
            self.k_done, self.rec.stats, timing or {}, inputs_rejected or {},
            perception=[] if sur is None else sur.summary(),
            links=self.link_summary(),
            birdseye={} if sur is None else sur.birdseye(),
            figure=self.rec.plot_series(),
            collision_speed_mps=self.collision_speed_mps,
            maneuvers=records, formation=platoons, formation_on_road=on_road,
            energy=[] if self.rec.energy is None else self.rec.energy.summary(),
        )  # fmt: skip

    def trace(self) -> Trace | None:
        """The whole record, read back from its chunk files (``RecordOptions.keep_trace``;
        None without), after ``finish``."""
        self.finish()
        return self.rec.trace()
