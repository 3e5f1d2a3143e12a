"""The road: a 2-D reference line of straights, arcs and clothoids, with lanes beside it.

Geometry (ISO 8855 axes: x forward, y to the left, angles counter-clockwise):

- The reference line is the left edge of the platoon's carriageway (the centre line of a
  two-way road). A point of the road is (s, d): arc length s along the reference line and
  lateral offset d from it, positive to the left. The platoon's direction has ``lanes`` lanes
  numbered from the right, lane j's centre at d = -(lanes - j - 0.5) w; the oncoming direction's
  ``oncoming_lanes`` lie at d = (m + 0.5) w, m = 0, 1, ...
- Each segment has a curvature kappa(s) (1/m, positive turning left) that is constant on an
  arc (kappa = 1/R) and on a straight (0), and linear in s on a clothoid (an Euler spiral, the
  transition road builders put between a straight and an arc so that the steering angle
  changes at a constant rate). Heading psi(s) = integral of kappa; X, Y = integrals of cos psi,
  sin psi. The table is sampled every ``STEP_M`` and points between samples interpolated (the
  error of a chord on a 250 m arc at 1 m steps is 0.5 mm).
- The point (s, d) is (X(s) - d sin psi(s), Y(s) + d cos psi(s)).
- Before s = 0 the road comes straight (a run-up for the cars that start behind the origin);
  the segments repeat until the road is as long as the run needs (``build``), so a road file
  describes one lap of a course whose curvature ends where it starts.

A road file (TOML, ``--road FILE`` or the built-in names of ``BUILTIN``)::

    name = "s-curves"
    lanes = 3                # lanes in the platoon's direction
    lane_width_m = 3.5
    platoon_lane = 1         # 0 is the rightmost
    oncoming_lanes = 0       # lanes of the other direction (a two-way road if > 0)
    post_spacing_m = 50.0    # guard-rail posts at the right edge (0: none), radar reflectors
    sign_spacing_m = 250.0   # signs beyond the right shoulder (0: none)
    [[segment]]
    kind = "straight"        # straight | arc | clothoid
    length_m = 300.0
    [[segment]]
    kind = "clothoid"
    length_m = 80.0
    to_radius_m = 250.0      # the curvature the clothoid ends at (signed: + left); absent: 0
    [[segment]]
    kind = "arc"
    length_m = 250.0
    radius_m = 250.0
    grade = 0.0              # optional on any segment: rise over run (the plant takes it)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from platoon.errors import ConfigError

STEP_M = 1.0  # the geometry table's spacing
RUN_UP_M = 2000.0  # straight road before s = 0

Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]


class Segment(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    kind: Literal["straight", "arc", "clothoid"]
    length_m: Pos
    radius_m: float | None = None  # an arc's (signed: + turns left)
    to_radius_m: float | None = None  # the curvature a clothoid ends at; None: straight
    grade: float = 0.0


class RoadSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str = "road"
    lanes: Annotated[int, msgspec.Meta(ge=1, le=6)] = 3
    lane_width_m: Annotated[float, msgspec.Meta(ge=2.5, le=5.0)] = 3.5
    platoon_lane: Annotated[int, msgspec.Meta(ge=0)] = 1
    oncoming_lanes: Annotated[int, msgspec.Meta(ge=0, le=6)] = 0
    post_spacing_m: NonNeg = 50.0
    sign_spacing_m: NonNeg = 250.0
    segment: list[Segment] = msgspec.field(default_factory=list)

    def __post_init__(self) -> None:
        if self.platoon_lane >= self.lanes:
            raise ValueError(f"platoon_lane {self.platoon_lane} is not one of {self.lanes} lanes")
        if not self.segment:
            raise ValueError("a road needs at least one [[segment]]")
        kappa = 0.0
        for n, seg in enumerate(self.segment, 1):
            if seg.kind == "arc":
                if seg.radius_m is None or abs(seg.radius_m) < 10.0:
                    raise ValueError(f"segment {n}: an arc needs radius_m of at least 10 m")
                if abs(1.0 / seg.radius_m - kappa) > 1e-9:
                    raise ValueError(
                        f"segment {n}: the arc's curvature jumps from {kappa:.4g} 1/m "
                        "(put a clothoid between)"
                    )
            elif seg.kind == "straight":
                if abs(kappa) > 1e-9:
                    raise ValueError(
                        f"segment {n}: a straight after curvature {kappa:.4g} 1/m "
                        "(put a clothoid between)"
                    )
            elif seg.to_radius_m is not None and abs(seg.to_radius_m) < 10.0:
                raise ValueError(f"segment {n}: to_radius_m of at least 10 m")
            if abs(seg.grade) > 0.15:
                raise ValueError(f"segment {n}: grade {seg.grade} beyond 15 %")
            kappa = _end_curvature(seg, kappa)
        if abs(kappa) > 1e-9:
            raise ValueError("the road must end straight (its segments repeat)")

    def lane_center_m(self, lane: int) -> float:
        """d of a platoon-direction lane's centre (0 is the rightmost)."""
        return -(self.lanes - lane - 0.5) * self.lane_width_m

    def oncoming_center_m(self, lane: int) -> float:
        return (lane + 0.5) * self.lane_width_m

    def lane_of(self, d_m: float) -> int | None:
        """The platoon-direction lane whose band holds offset d (None: not on it)."""
        j = math.floor(d_m / self.lane_width_m + self.lanes)
        return j if 0 <= j < self.lanes else None


def _end_curvature(seg: Segment, kappa0: float) -> float:
    if seg.kind == "arc":
        assert seg.radius_m is not None
        return 1.0 / seg.radius_m
    if seg.kind == "clothoid":
        return 0.0 if seg.to_radius_m is None else 1.0 / seg.to_radius_m
    return 0.0


def read_road(path: str | Path) -> RoadSpec:
    """A road file (module docstring); one line naming the problem otherwise."""
    p = Path(path)
    try:
        return msgspec.toml.decode(p.read_bytes(), type=RoadSpec)
    except OSError as exc:
        raise ConfigError(f"--road {p}: cannot read it ({exc.strerror or exc})") from None
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"--road {p}: {exc}") from None


def s_curves(radius_m: float = 250.0, arc_m: float = 200.0, clothoid_m: float = 80.0) -> RoadSpec:
    """S-curves: straight, left arc, right arc, with clothoids between, and back."""
    seg = Segment
    return RoadSpec(
        name="s-curves",
        segment=[
            seg("straight", 400.0),
            seg("clothoid", clothoid_m, to_radius_m=radius_m),
            seg("arc", arc_m, radius_m=radius_m),
            seg("clothoid", 2 * clothoid_m, to_radius_m=-radius_m),
            seg("arc", arc_m, radius_m=-radius_m),
            seg("clothoid", clothoid_m),
            seg("straight", 300.0),
        ],
    )


def motorway_grades(
    grade: float = 0.02, flat_m: float = 600.0, slope_m: float = 1000.0
) -> RoadSpec:
    """A straight three-lane motorway that climbs and falls: flat, up at ``grade``, flat,
    down, repeated. 2 % takes a 40 t truck 90 % of its power at 85 km/h (the EU's motorways
    climb at up to 4-5 % on short stretches)."""
    seg = Segment
    return RoadSpec(
        name="motorway-grades",
        segment=[
            seg("straight", flat_m),
            seg("straight", slope_m, grade=grade),
            seg("straight", flat_m),
            seg("straight", slope_m, grade=-grade),
        ],
    )


BUILTIN = {
    "straight": RoadSpec(name="straight", segment=[Segment("straight", 1000.0)]),
    "s-curves": s_curves(),
    "motorway-grades": motorway_grades(),
}


class Road:
    """A road spec laid out as a table of (X, Y, psi, kappa, grade) at every ``STEP_M``."""

    __slots__ = ("_c", "_grade", "_kappa", "_n", "_psi", "_s", "_x", "_y", "spec")

    def __init__(self, spec: RoadSpec, length_m: float) -> None:
        self.spec = spec
        # Curvature and grade per step, the segments repeated until the road is long enough.
        kap: list[float] = [0.0] * round(RUN_UP_M / STEP_M)
        grade: list[float] = [0.0] * len(kap)
        total = 0.0
        kappa = 0.0
        while total < length_m + 500.0:
            for seg in spec.segment:
                k1 = _end_curvature(seg, kappa)
                n = max(1, round(seg.length_m / STEP_M))
                for j in range(n):
                    f = (j + 0.5) / n
                    kap.append(kappa + (k1 - kappa) * f if seg.kind == "clothoid" else k1)
                    grade.append(seg.grade)
                kappa = k1
                total += n * STEP_M
        k = np.asarray(kap)
        psi = np.concatenate([[0.0], np.cumsum(k * STEP_M)])
        # Midpoint headings integrate X and Y (exact for the arcs of one step).
        mid = 0.5 * (psi[:-1] + psi[1:])
        chord = np.where(np.abs(k) > 1e-12, np.sinc(k * STEP_M / (2 * np.pi)), 1.0) * STEP_M
        x = np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        i0 = round(RUN_UP_M / STEP_M)
        x -= x[i0]
        y -= y[i0]
        self._s = -RUN_UP_M
        self._n = len(psi) - 1
        self._x, self._y, self._psi = x.tolist(), y.tolist(), psi.tolist()
        self._kappa = [*kap, kap[-1]]
        self._grade = [*grade, grade[-1]]
        self._c = (x, y, psi)

    @property
    def length_m(self) -> float:
        return self._n * STEP_M + self._s

    def _index(self, s_m: float) -> tuple[int, float]:
        u = (s_m - self._s) / STEP_M
        i = int(u)
        if i < 0:
            return 0, 0.0
        if i >= self._n:
            return self._n - 1, 1.0
        return i, u - i

    def pose(self, s_m: float, d_m: float = 0.0) -> tuple[float, float, float]:
        """(X, Y, heading) of the road point (s, d)."""
        i, f = self._index(s_m)
        x, y, p = self._x, self._y, self._psi
        psi = p[i] + (p[i + 1] - p[i]) * f
        # On the arc of one step: the chord interpolation's error is below 0.5 mm (R >= 250 m).
        X = x[i] + (x[i + 1] - x[i]) * f - d_m * math.sin(psi)
        Y = y[i] + (y[i + 1] - y[i]) * f + d_m * math.cos(psi)
        return X, Y, psi

    def curvature(self, s_m: float) -> float:
        return self._kappa[self._index(s_m)[0]]

    def grade(self, s_m: float) -> float:
        return self._grade[self._index(s_m)[0]]

    def points(self, s_m: np.ndarray, d_m: np.ndarray | float) -> tuple[np.ndarray, ...]:
        """(X, Y, heading) of many road points at once."""
        x, y, psi = self._c
        u = (np.asarray(s_m) - self._s) / STEP_M
        idx = u.astype(int)
        if idx.min() < 0 or idx.max() >= self._n:  # (beyond the table: its ends)
            idx = np.clip(idx, 0, self._n - 1)
            f = np.clip(u - idx, 0.0, 1.0)
        else:
            f = u - idx
        p = psi[idx] + (psi[idx + 1] - psi[idx]) * f
        X = x[idx] + (x[idx + 1] - x[idx]) * f - d_m * np.sin(p)
        Y = y[idx] + (y[idx + 1] - y[idx]) * f + d_m * np.cos(p)
        return X, Y, p


def road_spec(name_or_path: str | Path) -> RoadSpec:
    """A built-in road by name, or a road file."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN:
        return BUILTIN[name_or_path]
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        known = ", ".join(sorted(BUILTIN))
        raise ConfigError(f"--road {name_or_path}: no such road file or built-in road ({known})")
    return read_road(p)
