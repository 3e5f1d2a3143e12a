"""The platoon's surroundings on a road with lanes: what each follower's radar, camera and gyro
report every scan, which vehicle truly is its in-lane target, and how the agents' choices score.

Used by the world (``platoon.sim.world.world``) when the scenario has a scene (a road with lanes and
traffic); without one the world keeps its single-lane road, where the radar's only object is
the predecessor.

Per scan (every 50 ms), for each follower i:

- the traffic advances to the scan's time (IDM at the scan period), every vehicle's lateral
  offset is set (``platoon.sim.scene.traffic``);
- the radar (``platoon.sim.world.radar.EsrRadar``) reports the snapshot of every object; the camera
  (``platoon.sim.world.camera.LaneCamera``) the own lane's lines; the gyro the yaw rate
  v kappa(s) + the heading's rate, with 0.003 rad/s of noise (an automotive MEMS gyro's 0.1-0.2
  deg/s; assumed);
- the truth: the nearest vehicle going the same way whose rear bumper's centre lies in i's lane
  and ahead of i, within the radar's long range (174 m), or none;
- the agent's report of the scan (the slots it chose, and its baselines') is mapped to objects
  through the radar's slots at that scan and scored: right (the true target, or correctly
  none), wrong, or missed (none where there is one). A change of the chosen object is a
  ``target`` event; its ``latency_s`` is the time since the truth changed to that object.
- a collision with any vehicle (the platoon's or traffic) ends the run: a car overlapping i
  laterally (|d - d_i| below the half widths' sum) with its rear at or behind i's front.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

from platoon.agent.perception import LaneLine, RadarTrack
from platoon.sim.car.sensors import NoiseStream, SensorParams
from platoon.sim.outputs.records import Event, PerceptionSummary
from platoon.sim.scene.traffic import Scene, SceneSpec
from platoon.sim.world.camera import CameraParams, LaneCamera
from platoon.sim.world.radar import KIND_CAR, KIND_POST, KIND_SIGN, EsrParams, EsrRadar, Snapshot

T = TypeVar("T")

GYRO_SIGMA_RADPS = 0.003
_GYRO_STREAM = 0x4759  # "GY"
TRUTH_RANGE_M = 174.0
FIGURE_EVERY_SCANS = 10  # the bird's-eye record: every 0.5 s ...
FIGURE_FRAMES = 1000  # ... at most this many frames (then every 1 s, 2 s, ...: past 500 s)
LATERAL_SAMPLES = 5000  # Figure 10's record per follower: every scan up to 250 s, then fewer
TRUTH_RECENT_S = 2.0  # a switch this soon after the truth changed is its answer


@dataclass
class Score:
    frames: int = 0
    right: int = 0
    wrong: int = 0
    missed: int = 0

    def add(self, chosen: int | None, truth: int | None) -> bool:
        self.frames += 1
        if chosen == truth:
            self.right += 1
            return True
        if chosen is None:
            self.missed += 1
        else:
            self.wrong += 1
        return False

    def accuracy(self) -> float | None:
        return self.right / self.frames if self.frames else None


@dataclass
class _Follower:
    chosen: Score = field(default_factory=Score)
    naive: Score = field(default_factory=Score)
    path: Score = field(default_factory=Score)
    last_chosen: int | None = -1  # -1: no report yet
    truth: int | None = None
    truth_since_s: float = 0.0
    pending: dict[int, tuple[int | None, list[int | None]]] = field(default_factory=dict)
    # A switch made before the truth changed: (its object, its time, its event).
    early: tuple[int | None, float, Event] | None = None
    min_gap_ahead_m: float = math.inf
    lines_gone: int = 0  # scans without either lane line


class Thinned(Generic[T]):
    """A record of every ``stride``-th item offered, at most ``cap`` kept: past it every second
    kept item goes and the stride doubles, so a figure's record does not grow with the run's
    length (a run of any length keeps between cap / 2 and cap evenly spaced items)."""

    __slots__ = ("_offered", "cap", "items", "stride")

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.stride = 1
        self.items: list[T] = []
        self._offered = 0

    def due(self) -> bool:
        """Whether the next item offered is kept (so that one not kept need not be made)."""
        return self._offered % self.stride == 0

    def offer(self, item: T) -> None:
        if self.due():
            self.items.append(item)
            if len(self.items) > self.cap:
                del self.items[1::2]
                self.stride *= 2
        self._offered += 1

    def skip(self) -> None:
        """An item not made because it was not ``due``."""
        self._offered += 1


@dataclass(frozen=True, slots=True)
class TargetSwitch:
    """A follower's chosen object changed: ``detail`` (from -> to), ``latency_s`` since the
    truth changed to it (None: it has not, or not lately), ``t_s`` the time of the scan."""

    detail: str
    latency_s: float | None
    t_s: float


@dataclass(slots=True)
class _Vehicles:
    """Every vehicle at one scan, indexed as ``Scene.lanes``: the platoon, then the traffic.
    s_m: its rear bumper's arc length; d_m: its lateral offset; v_mps, a_mps2: along the road
    (negative for an oncoming car); heading_rad: the platoon's own, NaN for traffic (which
    takes the road's); x_m, y_m: the rear bumper's centre on the plane."""

    ids: list[int] = field(default_factory=list)
    s_m: list[float] = field(default_factory=list)
    d_m: list[float] = field(default_factory=list)
    v_mps: list[float] = field(default_factory=list)
    a_mps2: list[float] = field(default_factory=list)
    half_width_m: list[float] = field(default_factory=list)
    heading_rad: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)


def describe(obj: int | None) -> str:
    if obj is None:
        return "none"
    if obj < Scene.TRAFFIC_ID0:
        return f"vehicle {obj}"
    if obj < Scene.STATIC_ID0:
        return f"car {obj}"
    return f"object {obj}"


class Surroundings:
    def __init__(
        self,
        spec: SceneSpec,
        n: int,
        lengths_m: Sequence[float],
        widths_m: Sequence[float],
        duration_s: float,
        seed: int,
        noisy: bool,
        sensors: SensorParams,
        dt_s: float,
    ) -> None:
        self.n = n
        self.lengths = list(lengths_m)  # the platoon's vehicles', front to back
        self.widths = list(widths_m)
        self.dt = dt_s
        self.scene = Scene(spec, 45.0 * duration_s + 1000.0, n, seed)
        self.road = self.scene.road
        self.radars = [EsrRadar(EsrParams(), sensors, seed, i, noisy) for i in range(n)]
        self.cameras = [LaneCamera(CameraParams(), seed, i, noisy) for i in range(n)]
        self._gyro = [NoiseStream(seed, i, _GYRO_STREAM) for i in range(n)]
        self._noisy = noisy
        self.tracks: list[list[RadarTrack]] = [[] for _ in range(n)]
        self.lanes: list[tuple[LaneLine, LaneLine] | None] = [None] * n
        self.yaw_rate = [0.0] * n
        self.followers = [_Follower() for _ in range(n)]
        self.collision = False
        self.collision_detail = ""
        self.collision_speed_mps: float | None = None  # the closing speed when it was seen
        # Per follower at the last scan: the gap to the vehicle truly ahead in its lane and
        # that vehicle's speed, or None (what its own AEB radar sees: platoon.sim.car.takeover).
        self.ahead: list[tuple[float, float] | None] = [None] * n
        sc = self.scene
        sx, sy, _ = self.road.points(sc.static_s, sc.static_d)
        self._static_ids = [Scene.STATIC_ID0 + j for j in range(len(sc.static_s))]
        self._static_lists = (sc.static_s.tolist(), sx.tolist(), sy.tolist())
        self._static_kinds = [KIND_SIGN if k == 1 else KIND_POST for k in sc.static_kind]
        self.figure: Thinned[dict[str, Any]] = Thinned(FIGURE_FRAMES)
        self._scan_no = 0
        self._lateral = [Thinned[tuple[float, float]](LATERAL_SAMPLES) for _ in range(n)]

    # -- one scan ----------------------------------------------------------------------------
    def scan(self, k: int, x: list[float], v: list[float], a: list[float]) -> None:
        """Everything the followers' sensors report at scan step k (platoon at front-bumper
        arc lengths x, speeds v, accelerations a), the truth they are scored against, and the
        figures' records (module docstring). Follower by follower, in order: the first
        collision seen is the run's."""
        t = k * self.dt
        sc = self.scene
        if t > sc.t_s:
            sc.step(sc.t_s, t - sc.t_s, x, v, self.lengths)
        sc.lateral(t)
        poses, veh = self._vehicles(x, v, a)
        snap = self._snapshot(veh)
        scan_no = self._scan_no
        self._scan_no += 1
        lanes = sc.lanes()  # (indexed as the vehicles: the platoon, then the traffic)
        n = self.n
        same_dir = [j for j in range(len(veh.ids)) if j < n or not sc.cars[j - n].spec.oncoming]
        for i in range(1, n):
            self._sense(i, scan_no, snap, poses[i], x[i], v[i], a[i], lanes[i])
            truth, gap_m, speed_mps = self._truth(i, x[i], v[i], veh, same_dir, lanes)
            self._note_truth(i, k, t, truth, gap_m, speed_mps)
        if scan_no % FIGURE_EVERY_SCANS == 0:
            self._record_frame(t, veh)
        self._record_lateral(t, veh, lanes)

    def _vehicles(
        self, x: list[float], v: list[float], a: list[float]
    ) -> tuple[list[tuple[float, float, float]], _Vehicles]:
        """The platoon's poses (x, y, heading of each front bumper; the heading turned by the
        lateral motion) and every vehicle's state at this scan (``_Vehicles``)."""
        sc = self.scene
        road = self.road
        lengths, widths = self.lengths, self.widths
        veh = _Vehicles()
        poses = []
        for i in range(self.n):
            px, py, psi = road.pose(x[i], sc.platoon_d[i])
            h = psi + math.atan2(sc.platoon_d_rate[i], max(v[i], 1.0))
            poses.append((px, py, h))
            veh.ids.append(i)
            veh.s_m.append(x[i] - lengths[i])
            veh.d_m.append(sc.platoon_d[i])
            veh.v_mps.append(v[i])
            veh.a_mps2.append(a[i])
            veh.half_width_m.append(0.5 * widths[i])
            veh.heading_rad.append(h)
        for car in sc.cars:
            veh.ids.append(car.id)
            onc = car.spec.oncoming
            veh.s_m.append(car.s_m if onc else car.s_m - car.spec.length_m)
            veh.d_m.append(car.d_m)
            veh.v_mps.append(-car.v_mps if onc else car.v_mps)
            veh.a_mps2.append(-car.a_mps2 if onc else car.a_mps2)
            veh.half_width_m.append(0.5 * car.spec.width_m)
            veh.heading_rad.append(math.nan)
        return poses, veh

    def _snapshot(self, veh: _Vehicles) -> Snapshot:
        """What every radar sees at this scan: the vehicles (placed on the plane, which fills
        ``veh.x_m``, ``veh.y_m``), then the static objects (signs and posts, at rest)."""
        X, Y, road_psi = self.road.points(np.asarray(veh.s_m), np.asarray(veh.d_m))
        hd = np.asarray(veh.heading_rad)
        hd = np.where(np.isnan(hd), road_psi, hd)
        va, aa = np.asarray(veh.v_mps), np.asarray(veh.a_mps2)
        st_s, st_x, st_y = self._static_lists
        zeros = [0.0] * len(st_s)
        cos_h, sin_h = np.cos(hd), np.sin(hd)
        veh.x_m, veh.y_m = X.tolist(), Y.tolist()
        return Snapshot(
            ids=veh.ids + self._static_ids,
            s=veh.s_m + st_s,
            x=veh.x_m + st_x,
            y=veh.y_m + st_y,
            vx=(va * cos_h).tolist() + zeros,
            vy=(va * sin_h).tolist() + zeros,
            ax=(aa * cos_h).tolist() + zeros,
            ay=(aa * sin_h).tolist() + zeros,
            half_width=veh.half_width_m + [0.1] * len(st_s),
            kind=[KIND_CAR] * len(veh.ids) + self._static_kinds,
        )

    def _sense(
        self,
        i: int,
        scan_no: int,
        snap: Snapshot,
        pose: tuple[float, float, float],
        x_m: float,
        v_mps: float,
        a_mps2: float,
        lane: int | None,
    ) -> None:
        """Follower i's radar tracks, lane lines (none outside a lane) and gyro yaw rate, v
        kappa(s) with the gyro's noise."""
        sc, road = self.scene, self.road
        ex, ey, h = pose
        c, s = math.cos(h), math.sin(h)
        self.tracks[i] = self.radars[i].scan(
            scan_no, snap, i, (ex, ey, h), (v_mps * c, v_mps * s), (a_mps2 * c, a_mps2 * s), x_m
        )
        if lane is None:
            self.lanes[i] = None
        else:
            lane_w = sc.lane_width_m
            left_d = road.spec.lane_center_m(lane) + 0.5 * lane_w
            missing = sc.lines_missing(x_m)
            self.lanes[i] = self.cameras[i].frame(
                scan_no, road, x_m, sc.platoon_d[i], h, (left_d, left_d - lane_w), missing
            )
            if missing[0] and missing[1]:
                self.followers[i].lines_gone += 1
        yaw = v_mps * road.curvature(x_m)
        if self._noisy:
            yaw += GYRO_SIGMA_RADPS * self._gyro[i](scan_no)
        self.yaw_rate[i] = yaw

    def _truth(
        self,
        i: int,
        x_m: float,
        v_mps: float,
        veh: _Vehicles,
        same_dir: list[int],
        lanes: list[int | None],
    ) -> tuple[int | None, float, float]:
        """Follower i's true target (module docstring: the nearest vehicle going the same way
        with its rear in i's lane, ahead within TRUTH_RANGE_M), its gap and speed: (None, inf,
        0) without one. On the way, the first vehicle seen overlapping i is the run's
        collision."""
        L = self.lengths[i]
        half_width = 0.5 * self.widths[i]
        d_i = veh.d_m[i]
        lane = lanes[i]
        truth, best, best_v = None, math.inf, 0.0
        for j in same_dir:
            if j == i:
                continue
            gap = veh.s_m[j] - x_m
            if gap < -L - 5.0 or gap > TRUTH_RANGE_M:
                continue
            overlap = abs(veh.d_m[j] - d_i) < veh.half_width_m[j] + half_width and -L < gap <= 0.0
            if overlap and not self.collision:  # (the first one seen is the run's)
                self.collision = True
                self.collision_detail = f"vehicle {i} hit {describe(veh.ids[j])}"
                self.collision_speed_mps = v_mps - veh.v_mps[j]
            if gap > 0.0 and lane is not None and lanes[j] == lane and gap < best:
                truth, best, best_v = veh.ids[j], gap, veh.v_mps[j]
        return truth, best, best_v

    def _note_truth(
        self, i: int, k: int, t_s: float, truth: int | None, gap_m: float, speed_mps: float
    ) -> None:
        """Keep follower i's truth at scan step k: what its own AEB radar sees (``ahead``), the
        nearest gap, when the truth changed (an early switch to it gets its negative latency),
        and the truth with the radar's slots, to score the agent's report when it comes."""
        fol = self.followers[i]
        self.ahead[i] = None if truth is None else (gap_m, speed_mps)
        if gap_m < fol.min_gap_ahead_m:
            fol.min_gap_ahead_m = gap_m
        if truth != fol.truth:
            fol.truth, fol.truth_since_s = truth, t_s
            early = fol.early
            if early is not None and early[0] == truth and t_s - early[1] <= 1.0:
                early[2].latency_s = round(early[1] - t_s, 4)  # negative: ahead of it
            fol.early = None
        fol.pending[k] = (truth, self.radars[i].slot_objects())
        if len(fol.pending) > 64:  # reports that never came (a dead agent)
            fol.pending.pop(next(iter(fol.pending)))

    def _record_frame(self, t_s: float, veh: _Vehicles) -> None:
        """The bird's-eye figure's frame: the vehicles' positions and each follower's choice."""
        if not self.figure.due():
            self.figure.skip()
            return
        n, lengths = self.n, self.lengths
        m = len(veh.ids)
        self.figure.offer({
            "t_s": t_s, "x": veh.x_m[:m], "y": veh.y_m[:m], "ids": veh.ids,
            "s": [veh.s_m[j] + (lengths[j] if j < n else 0.0) for j in range(m)],
            "d": list(veh.d_m),
            "chosen": [f.last_chosen for f in self.followers],
        })  # fmt: skip

    def _record_lateral(self, t_s: float, veh: _Vehicles, lanes: list[int | None]) -> None:
        """Figure 10's record: each follower's chosen target, laterally, against its lane."""
        for i in range(1, self.n):
            ego_lane = lanes[i]
            chosen = self.followers[i].last_chosen
            if ego_lane is not None and chosen is not None and chosen in veh.ids:
                centre = self.road.spec.lane_center_m(ego_lane)
                self._lateral[i].offer((t_s, veh.d_m[veh.ids.index(chosen)] - centre))

    def birdseye(self) -> dict[str, Any]:
        """What the bird's-eye figure draws: the lane lines over the stretch the platoon
        drove, the vehicles every 0.5 s, follower 1's targets against its lane."""
        frames = self.figure.items
        if not frames:
            return {}
        spec = self.road.spec
        xs = [x for f in frames for x in f["x"]]
        s0 = min(-200.0, min(xs) - 50.0)
        s1 = self.scene.t_s * 40.0 + 300.0
        s = np.arange(s0, s1, 5.0)
        lines = []
        for j in range(spec.lanes + 1):
            X, Y, _ = self.road.points(s, -j * spec.lane_width_m)
            lines.append([X.round(2).tolist(), Y.round(2).tolist()])
        return {
            "lanes": lines,
            "lane_width_m": spec.lane_width_m,
            "frames": frames,
            "platoon": self.n,
            "lateral": [[list(r) for r in rows.items] for rows in self._lateral],
            "lanes_d": [-j * spec.lane_width_m for j in range(spec.lanes + 1)],
        }

    # -- the agents' answers -----------------------------------------------------------------
    def report(self, i: int, k: int, chosen: int, naive: int, path: int) -> TargetSwitch | None:
        """Follower i's report for its scan at (or, in real time, last before) tick k; returns
        a target switch when its chosen object changed."""
        fol = self.followers[i]
        if not fol.pending:
            return None
        key = k if k in fol.pending else max((t for t in fol.pending if t <= k), default=None)
        if key is None:
            return None
        truth, slots = fol.pending.pop(key)
        for old in [t for t in fol.pending if t < key]:
            del fol.pending[old]

        def obj(slot: int) -> int | None:
            return slots[slot] if 0 <= slot < len(slots) else None

        c = obj(chosen)
        fol.chosen.add(c, truth)
        fol.naive.add(obj(naive), truth)
        fol.path.add(obj(path), truth)
        if c != fol.last_chosen:
            first = fol.last_chosen == -1
            prev = fol.last_chosen
            fol.last_chosen = c
            if first:
                return None
            since = key * self.dt - fol.truth_since_s
            # (A switch back to a truth that did not change, after a wrong scan: no latency.)
            latency = round(since, 4) if c == truth and since <= TRUTH_RECENT_S else None
            return TargetSwitch(f"{describe(prev)} -> {describe(c)}", latency, key * self.dt)
        return None

    def early_switch(self, i: int, t_s: float, event: Event) -> None:
        """Follower i switched (``event``, at its scan's time ``t_s``: ``TargetSwitch.t_s``)
        to an object the truth has not yet changed to."""
        fol = self.followers[i]
        fol.early = (fol.last_chosen, t_s, event)

    def summary(self) -> list[PerceptionSummary]:
        """Per follower: how its target choice and its baselines' scored."""
        out = []
        for i in range(1, self.n):
            f = self.followers[i]
            out.append(PerceptionSummary(
                index=i,
                frames=f.chosen.frames,
                accuracy=f.chosen.accuracy(),
                wrong=f.chosen.wrong,
                missed=f.chosen.missed,
                baseline_accuracy=f.naive.accuracy(),
                baseline_wrong=f.naive.wrong,
                baseline_missed=f.naive.missed,
                yaw_rate_accuracy=f.path.accuracy(),
                yaw_rate_wrong=f.path.wrong,
                yaw_rate_missed=f.path.missed,
                min_gap_ahead_m=None if math.isinf(f.min_gap_ahead_m) else f.min_gap_ahead_m,
                both_lines_missing_ratio=f.lines_gone / max(1, self._scan_no),
            ))  # fmt: skip
        return out
