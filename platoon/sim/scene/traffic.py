"""What shares the road with the platoon: cars in the other lanes with their own IDM drivers,
oncoming cars, roadside objects (guard-rail posts, signs), and the platoon's own lateral
motion.

Every car is a point pair on the road: its front bumper's arc length ``s_m`` and its lateral
offset ``d_m`` (``platoon.sim.scene.road``); its rear bumper is ``length_m`` behind along the road.
A lane change moves d from one lane centre to another along a quintic (zero lateral speed and
acceleration at both ends: a smooth manoeuvre of ``duration_s``, the 3-5 s of a normal lane
change). Traffic cars follow the nearest vehicle ahead in their lane (platoon or traffic) with
the IDM (``platoon.sim.scene.drivers``); oncoming cars keep their speed.

Platoon vehicles keep their lane with a small lateral wander (a driver's or a lane-keeping
system's: about 0.1 m RMS at 0.05-0.2 Hz, two sinusoids of seeded phase), and, where a
scenario says so, change lane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from platoon.sim.scene.drivers import IdmParams, idm_accel
from platoon.sim.scene.road import Road, RoadSpec

WANDER_M = 0.1  # RMS of a lane-keeping car's lateral wander (each of two sinusoids: 0.071 m)


@dataclass(frozen=True)
class LaneChange:
    t_s: float  # when the lateral move starts
    to_lane: int  # the platoon-direction lane it ends in
    duration_s: float = 4.0


def quintic(u: float) -> float:
    """The smooth step 10u^3 - 15u^4 + 6u^5 on [0, 1] (zero slope and curvature at the ends)."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def quintic_rate(u: float) -> float:
    """d quintic / du."""
    if not 0.0 < u < 1.0:
        return 0.0
    return 30.0 * u * u * (1.0 - u) * (1.0 - u)


@dataclass
class TrafficSpec:
    """A traffic car: starts at arc length ``s_m`` (front bumper) in ``lane`` at ``v_mps``,
    drives towards ``v0_mps`` with the IDM; ``oncoming`` cars drive the other way in the
    oncoming ``lane`` at constant speed."""

    s_m: float
    lane: int
    v_mps: float
    v0_mps: float | None = None
    lane_changes: tuple[LaneChange, ...] = ()
    oncoming: bool = False
    idm: IdmParams = field(default_factory=lambda: IdmParams(time_gap_s=1.2))
    length_m: float = 4.5
    width_m: float = 1.8


@dataclass
class LaneLoss:
    """Lane lines missing (worn paint) for s in [s0, s1): ``side`` left, right or both."""

    s0_m: float
    s1_m: float
    side: str = "both"


@dataclass
class SceneSpec:
    road: RoadSpec
    traffic: list[TrafficSpec] = field(default_factory=list)
    lane_loss: list[LaneLoss] = field(default_factory=list)
    # Lane changes of platoon vehicles, by vehicle index.
    platoon_lane_changes: dict[int, tuple[LaneChange, ...]] = field(default_factory=dict)
    # Platoon vehicles that start in another lane than the platoon's (a joiner), by index.
    platoon_lanes: dict[int, int] = field(default_factory=dict)


class Mover:
    """A car's lateral position over time: its lane, lane changes, wander."""

    __slots__ = ("_changes", "_d0", "_lane", "_spec", "_w")

    def __init__(
        self, spec: RoadSpec, lane: int, changes: tuple[LaneChange, ...], wander: tuple[float, ...]
    ) -> None:
        self._spec = spec
        self._lane = lane
        self._d0 = spec.lane_center_m(lane)
        self._changes = tuple(sorted(changes, key=lambda c: c.t_s))
        self._w = wander  # (amplitude, angular frequency, phase) x 2, or ()

    def change_lane(self, change: LaneChange) -> None:
        """A lane change from now on (a driver's, when told: after any already planned)."""
        self._changes = tuple(sorted((*self._changes, change), key=lambda c: c.t_s))

    def target_lane(self, t_s: float) -> int:
        """The lane it is in or moving into at t."""
        lane = self._lane
        for c in self._changes:
            if c.t_s <= t_s:
                lane = c.to_lane
        return lane

    def lateral(self, t_s: float) -> tuple[float, float]:
        """(d, dd/dt) at t."""
        d, rate = self._d0, 0.0
        for c in self._changes:
            if t_s < c.t_s:
                break
            target = self._spec.lane_center_m(c.to_lane)
            u = (t_s - c.t_s) / c.duration_s
            step = target - d
            d += step * quintic(u)
            rate = step * quintic_rate(u) / c.duration_s if u < 1.0 else 0.0
        w = self._w
        if w:
            for j in range(0, len(w), 3):
                amp, om, ph = w[j], w[j + 1], w[j + 2]
                d += amp * math.sin(om * t_s + ph)
                rate += amp * om * math.cos(om * t_s + ph)
        return d, rate


def wander(seed: int, vehicle: int) -> tuple[float, ...]:
    rng = np.random.default_rng([seed & 0xFFFF_FFFF, vehicle, 0x5741])  # "WA"
    amp = WANDER_M / math.sqrt(2.0)  # two sinusoids of equal amplitude: RMS WANDER_M
    out: list[float] = []
    for _ in range(2):
        f = float(rng.uniform(0.05, 0.2))
        out += [amp, 2.0 * math.pi * f, float(rng.uniform(0.0, 2.0 * math.pi))]
    return tuple(out)


@dataclass
class Car:
    """A traffic car's state."""

    id: int  # object id in the scene (platoon vehicles are 0..N-1)
    s_m: float
    v_mps: float
    a_mps2: float
    mover: Mover
    spec: TrafficSpec
    d_m: float = 0.0
    d_rate_mps: float = 0.0


class Scene:
    """The road and everything on it but the platoon's longitudinal motion (the world's)."""

    TRAFFIC_ID0 = 1000  # traffic cars' ids: 1000, 1001, ... (platoon vehicles: 0..N-1)
    STATIC_ID0 = 100_000  # roadside objects' ids

    def __init__(self, spec: SceneSpec, length_m: float, n_platoon: int, seed: int) -> None:
        self.spec = spec
        rs = spec.road
        self.road = Road(rs, length_m)
        self.lane_width_m = rs.lane_width_m
        self.platoon = [
            Mover(
                rs,
                spec.platoon_lanes.get(i, rs.platoon_lane),
                spec.platoon_lane_changes.get(i, ()),
                wander(seed, i),
            )
            for i in range(n_platoon)
        ]
        self.cars = [
            Car(
                self.TRAFFIC_ID0 + j,
                t.s_m,
                t.v_mps,
                0.0,
                Mover(rs, t.lane, t.lane_changes, ()),
                t,
                d_m=rs.oncoming_center_m(t.lane) if t.oncoming else rs.lane_center_m(t.lane),
            )
            for j, t in enumerate(spec.traffic)
        ]
        # Roadside objects: (s, d, kind) with kind 0 post, 1 sign.
        edge = -rs.lanes * rs.lane_width_m
        statics: list[tuple[float, float, int]] = []
        if rs.post_spacing_m > 0:
            s = -200.0
            while s < self.road.length_m:
                statics.append((s, edge - 1.0, 0))
                s += rs.post_spacing_m
        if rs.sign_spacing_m > 0:
            s = 120.0
            while s < self.road.length_m:
                statics.append((s, edge - 4.0, 1))
                s += rs.sign_spacing_m
        statics.sort()
        self.static_s = np.asarray([o[0] for o in statics])
        self.static_d = np.asarray([o[1] for o in statics])
        self.static_kind = np.asarray([o[2] for o in statics], dtype=int)
        self.platoon_d = [0.0] * n_platoon
        self.platoon_d_rate = [0.0] * n_platoon
        for i, m in enumerate(self.platoon):
            self.platoon_d[i], self.platoon_d_rate[i] = m.lateral(0.0)
        self.t_s = 0.0
        self._lanes: list[int | None] | None = None

    # -- lanes ---------------------------------------------------------------------------------
    def lane_of(self, d_m: float) -> int | None:
        return self.spec.road.lane_of(d_m)

    def lanes(self) -> list[int | None]:
        """The lane of every vehicle where it is now: the platoon's (0..N-1), then each
        traffic car's (``lane_of``; an oncoming car's is None). Found once between moves: the
        scan's truth and the next step's traffic read the same list."""
        if self._lanes is None:
            lane_of = self.spec.road.lane_of
            self._lanes = [lane_of(d) for d in self.platoon_d] + [lane_of(c.d_m) for c in self.cars]
        return self._lanes

    def lines_missing(self, s_m: float) -> tuple[bool, bool]:
        """(left missing, right missing) of the lane lines at arc length s."""
        left = right = False
        for ll in self.spec.lane_loss:
            if ll.s0_m <= s_m < ll.s1_m:
                left = left or ll.side in ("left", "both")
                right = right or ll.side in ("right", "both")
        return left, right

    # -- time ----------------------------------------------------------------------------------
    def lateral(self, t_s: float) -> None:
        """Every platoon vehicle's lateral offset at t."""
        for i, m in enumerate(self.platoon):
            self.platoon_d[i], self.platoon_d_rate[i] = m.lateral(t_s)
        self._lanes = None

    def step(self, t_s: float, dt_s: float, platoon_s: list[float], platoon_v: list[float],
             lengths_m: Sequence[float]) -> None:  # fmt: skip
        """Advance the traffic from t to t + dt: IDM behind the nearest vehicle ahead in its
        lane (platoon vehicles included), oncoming cars at constant speed."""
        cars = self.cars
        # Who is where: (rear s, speed, lane) of every same-direction vehicle.
        lanes = self.lanes()
        n = len(platoon_s)
        rears: list[tuple[float, float, int | None]] = []
        for i, s in enumerate(platoon_s):
            rears.append((s - lengths_m[i], platoon_v[i], lanes[i]))
        for j, c in enumerate(cars):
            if not c.spec.oncoming:
                rears.append((c.s_m - c.spec.length_m, c.v_mps, lanes[n + j]))
        self._lanes = None  # (the cars move)
        for c in cars:
            c.d_m, c.d_rate_mps = c.mover.lateral(t_s)
            if c.spec.oncoming:
                c.d_m = self.spec.road.oncoming_center_m(c.spec.lane)
                c.s_m -= c.v_mps * dt_s
                continue
            lane = self.lane_of(c.d_m)
            # The lane it is moving into counts too (a car changing lanes watches both).
            target = c.mover.target_lane(t_s)
            gap, v_lead = None, 0.0
            for rs, rv, rl in rears:
                if rl is not None and rl in (lane, target) and rs > c.s_m:
                    g = rs - c.s_m
                    if gap is None or g < gap:
                        gap, v_lead = g, rv
            v0 = c.spec.v0_mps if c.spec.v0_mps is not None else c.spec.v_mps
            a = idm_accel(c.v_mps, max(v0, 0.1), gap, c.v_mps - v_lead, c.spec.idm)
            a = max(a, -8.0)
            v = c.v_mps + a * dt_s
            if v < 0.0:
                v, a = 0.0, -c.v_mps / dt_s
            c.s_m += 0.5 * (c.v_mps + v) * dt_s
            c.v_mps, c.a_mps2 = v, a
        self.t_s = t_s + dt_s
        self.lateral(self.t_s)
