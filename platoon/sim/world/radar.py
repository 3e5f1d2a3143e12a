"""A Delphi ESR-like radar: what a car's radar reports of the scene every 50 ms scan.

From ground truth (``platoon.sim.scene.traffic.Scene``) to the 64 track slots of the DBC's
0x500-0x53F frames, in physical units (the DBC's quantisation comes after, as for every sensor):

- **Two beams** (``EsrParams``, facts.md "Delphi ESR 2.5"): long range 174 m within +-10 deg, mid
  range 60 m within +-45 deg. An object is seen if its reflection point (the rear bumper's centre
  of a car going the same way, the front of an oncoming one, a post or a sign) is in either.
- **Polar measurements** from the radar at the front bumper's centre, in the car's axes
  (x forward, y left; the ESR's angle is positive to the right): range, angle, range rate (the
  relative velocity along the line of sight) and range acceleration, with the noise of
  ``SensorParams`` (range 0.125 m within 60 m, 0.25 m beyond; angle 0.5 / 0.25 deg; range rate
  0.06 m/s) and 0.2 m/s^2 on the range acceleration (an assumed figure: the ESR's is not in its
  datasheet).
- **Occlusion**: a car whose reflection point lies behind a nearer car (within the angle the
  nearer car's width spans) is not seen.
- **Detection probability** per scan: 0.98 for a car, 0.9 for a sign, 0.6 for a guard-rail
  post (a post's small cross-section flickers); roadside objects give stationary tracks, as a
  real ESR's do.
- **Tracks**: an object keeps its slot while it is tracked (its id for the host); a new object
  takes the lowest free slot with status NEW, then UPDATED; an object missed by a scan is
  coasted (status COASTED, the last measurement moved on by its range rate) for up to
  ``coast_scans`` scans, then its slot is freed (status NONE, once).

Randomness is a pure function of (seed, car, scan, object, draw) (a counter-based hash), so
both backends and any order of evaluation give the same scans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from platoon.agent.can_io import RADAR_TRACKS, TRACK_COASTED, TRACK_NEW, TRACK_NONE, TRACK_UPDATED
from platoon.agent.perception import RadarTrack
from platoon.sim.car.sensors import SensorParams

KIND_CAR, KIND_POST, KIND_SIGN = 0, 1, 2


class EsrParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    long_range_m: float = 174.0
    long_fov_deg: float = 10.0
    mid_range_m: float = 60.0
    mid_fov_deg: float = 45.0
    p_detect_car: float = 0.98
    p_detect_sign: float = 0.9
    p_detect_post: float = 0.6
    range_accel_sigma_mps2: float = 0.2
    coast_scans: int = 3


@dataclass
class Snapshot:
    """Every object the radar could see at one scan, a list each (one entry per object)."""

    ids: list[int]
    s: list[float]  # arc length of the reflection point (for a quick cull)
    x: list[float]  # world X, Y of the reflection point
    y: list[float]
    vx: list[float]
    vy: list[float]
    ax: list[float]
    ay: list[float]
    half_width: list[float]
    kind: list[int]  # KIND_*


_K1, _K2, _K3 = 0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB
_MASK = 0xFFFF_FFFF_FFFF_FFFF


def _mix_int(z: int) -> int:
    """splitmix64's finaliser (Steele, Lea, Flood 2014) on a Python int."""
    z = (z + _K1) & _MASK
    z = ((z ^ (z >> 30)) * _K2) & _MASK
    z = ((z ^ (z >> 27)) * _K3) & _MASK
    return z ^ (z >> 31)


def _mix(z: np.ndarray) -> np.ndarray:
    """The same on uint64 arrays (their arithmetic wraps modulo 2^64, as the hash needs)."""
    z = z + np.uint64(_K1)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_K2)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_K3)
    return np.asarray(z ^ (z >> np.uint64(31)))


def uniforms(key: tuple[int, ...], ids: np.ndarray, draws: int) -> np.ndarray:
    """U(0, 1) of shape (draws, len(ids)): a pure function of (key, id, draw), by a
    counter-based hash (splitmix64 of the key, the id and the draw's number)."""
    h = 0
    for part in key:
        h = _mix_int(h ^ (part & _MASK))
    z = (ids.astype(np.uint64) * np.uint64(0x100000001B3)) ^ np.uint64(h)
    z = z[None, :] + (np.arange(1, draws + 1, dtype=np.uint64) * np.uint64(_K2))[:, None]
    z = _mix(_mix(z))
    return ((z >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def _uniforms(key: int, obj: int) -> list[float]:
    """Ten U(0, 1) for one object at one scan: five hashes of (key, object, draw), two 32-bit
    halves each."""
    out = []
    z = (obj * 0x100000001B3) ^ key
    for j in range(1, 6):
        h = _mix_int(z + j * _K2)
        out.append(((h >> 32) + 0.5) * (1.0 / 4294967296.0))
        out.append(((h & 0xFFFF_FFFF) + 0.5) * (1.0 / 4294967296.0))
    return out


def _normal(u1: float, u2: float) -> float:
    """Box-Muller: a standard normal from two uniforms."""
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def normals(u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Box-Muller: a standard normal from two uniforms."""
    return np.asarray(np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2))


@dataclass(slots=True)
class _Slot:
    obj: int
    track: RadarTrack
    missed: int = 0


class EsrRadar:
    """One car's radar: its slots and what it reports of a snapshot."""

    __slots__ = (
        "_cos_long",
        "_cos_mid",
        "_fov_deg",
        "_noisy",
        "_p",
        "_s",
        "_seed",
        "_vehicle",
        "slots",
    )

    def __init__(
        self, params: EsrParams, sensors: SensorParams, seed: int, vehicle: int, noisy: bool
    ) -> None:
        self._p = params
        self._s = sensors
        self._seed = seed
        self._vehicle = vehicle
        self._noisy = noisy
        self.slots: list[_Slot | None] = [None] * RADAR_TRACKS
        self._cos_long = math.radians(params.long_fov_deg)
        self._cos_mid = math.radians(params.mid_fov_deg)
        self._fov_deg = max(params.mid_fov_deg, params.long_fov_deg)

    def slot_objects(self) -> list[int | None]:
        """The object in each slot (None: free), as the last scan left them."""
        return [None if sl is None else sl.obj for sl in self.slots]

    def scan(
        self,
        scan_no: int,
        snap: Snapshot,
        ego_id: int,
        pose: tuple[float, float, float],
        vel: tuple[float, float],
        acc: tuple[float, float],
        s_ego_m: float,
    ) -> list[RadarTrack]:
        """The scan's tracks, by slot: every occupied slot, and a NONE for each slot freed now.
        ``pose``: (X, Y, heading) of the radar; ``vel``, ``acc``: the car's, in world axes.
        (Plain Python: a scan sees a few tens of objects, where numpy's per-call cost is more
        than the arithmetic.)"""
        p, sp = self._p, self._s
        ex, ey, psi = pose
        c, s = math.cos(psi), math.sin(psi)
        lo_s, hi_s = s_ego_m - 2.0, s_ego_m + p.long_range_m + 5.0
        long_r, mid_r = p.long_range_m, p.mid_range_m
        long_b, mid_b = self._cos_long, self._cos_mid
        cands: list[tuple[float, float, int]] = []  # (range, bearing, row)
        xs, ys = snap.x, snap.y
        for j, sj in enumerate(snap.s):
            if not lo_s < sj < hi_s or snap.ids[j] == ego_id:
                continue
            dx, dy = xs[j] - ex, ys[j] - ey
            fx = c * dx + s * dy
            if fx <= 0.5:
                continue
            fy = -s * dx + c * dy
            r = math.hypot(fx, fy)
            b = math.atan2(fy, fx)
            ab = -b if b < 0.0 else b
            if (r <= long_r and ab <= long_b) or (r <= mid_r and ab <= mid_b):
                cands.append((r, b, j))
        cands.sort()
        key = _mix_int(_mix_int(_mix_int(self._seed & _MASK) ^ self._vehicle) ^ scan_no)
        shadows: list[tuple[float, float]] = []
        seen: dict[int, tuple[float, float, float, float]] = {}
        noisy = self._noisy
        for r, b, j in cands:
            obj = snap.ids[j]
            kind = snap.kind[j]
            occluded = False
            for lo, hi in shadows:
                if lo <= b <= hi:
                    occluded = True
                    break
            if kind == KIND_CAR:
                half = math.atan2(snap.half_width[j], r)
                shadows.append((b - half, b + half))
            u = _uniforms(key, obj)
            pd = (
                p.p_detect_car if kind == KIND_CAR
                else (p.p_detect_sign if kind == KIND_SIGN else p.p_detect_post)
            )  # fmt: skip
            if occluded or u[0] >= pd:
                continue
            ux, uy = (xs[j] - ex) / r, (ys[j] - ey) / r
            rate = (snap.vx[j] - vel[0]) * ux + (snap.vy[j] - vel[1]) * uy
            racc = (snap.ax[j] - acc[0]) * ux + (snap.ay[j] - acc[1]) * uy
            ang = math.degrees(b)
            if noisy:
                mid = r <= sp.radar_mid_range_m
                r += (sp.radar_range_sigma_mid_m if mid else sp.radar_range_sigma_long_m) * _normal(
                    u[1], u[2]
                )
                ang += (
                    sp.radar_angle_sigma_mid_deg if mid else sp.radar_angle_sigma_long_deg
                ) * _normal(u[3], u[4])
                rate += sp.radar_range_rate_sigma_mps * _normal(u[5], u[6])
                racc += p.range_accel_sigma_mps2 * _normal(u[7], u[8])
            # The angle it reports lies within its field of view, noise or not (the guard on
            # the agent's bus holds it to that); positive to the right: the negative bearing.
            fov = self._fov_deg
            ang = fov if ang > fov else (-fov if ang < -fov else ang)
            seen[obj] = (r if r > 0.0 else 0.0, -ang, rate, racc)
        return self._assign(seen)

    def _assign(self, seen: dict[int, tuple[float, float, float, float]]) -> list[RadarTrack]:
        slots = self.slots
        out: list[RadarTrack] = []
        placed: set[int] = set()
        freed: set[int] = set()  # a slot freed by this scan is not reused by it (one frame each)
        for n, sl in enumerate(slots):
            if sl is None:
                continue
            m = seen.get(sl.obj)
            if m is not None:
                sl.track = RadarTrack(m[0], m[1], m[2], TRACK_UPDATED, n, m[3])
                sl.missed = 0
                placed.add(sl.obj)
            elif sl.missed < self._p.coast_scans:
                t = sl.track
                sl.track = RadarTrack(
                    t.range_m + t.range_rate_mps * 0.05, t.angle_deg, t.range_rate_mps,
                    TRACK_COASTED, n, t.range_accel_mps2,
                )  # fmt: skip
                sl.missed += 1
            else:
                slots[n] = None
                freed.add(n)
                out.append(RadarTrack(0.0, 0.0, 0.0, TRACK_NONE, n))
        free = (n for n, sl in enumerate(slots) if sl is None and n not in freed)
        # New objects, nearest first, into the lowest free slots (what does not fit is dropped).
        for obj, m in sorted(seen.items(), key=lambda kv: kv[1][0]):
            if obj in placed:
                continue
            slot = next(free, None)
            if slot is None:
                break
            slots[slot] = _Slot(obj, RadarTrack(m[0], m[1], m[2], TRACK_NEW, slot, m[3]))
        out.extend(sl.track for sl in slots if sl is not None)
        out.sort(key=lambda t: t.slot)
        return out
