"""Perception: from the radar's tracks and the camera's lane lines to the in-lane target the
controller follows (paper section "Perception", Figures 8-10, eqs. 8-16).

Axes are the car's, ISO 8855: x forward, y to the left (the ESR's angle is positive to the
right, so y = -r sin(angle)); the paper writes eq. 16 with y to the right.

Per radar scan:

1. polar to Cartesian from the bumper-mounted radar, eqs. (8-9): x = r cos(a), y = -r sin(a);
2. into the camera's axes, eqs. (12-13): x' = x + dx (the camera sits dx behind the radar),
   y' = y;
3. the lane's boundaries at each object's distance, eqs. (14-15): LB = y_l(x'), RB = y_r(x')
   with the camera's cubics y(x) = C0 + C1 x + C2 x^2 + C3 x^3 (eqs. 10-11);
4. the in-lane test, eq. (16) in these axes: RB < y' < LB; the nearest in-lane object
   (longitudinally) is the target.

What a real system needs beyond the paper (``LaneModel``, ``select_target``):

- one line missing (quality below 2): a synthetic one a lane width from the other;
- both missing: the last pair seen, moved by the car's own travel and yaw since, for up to
  ``HOLD_S``; after that the path the yaw rate predicts (curvature = yaw rate / speed), a
  lane wide, which is a straight window when there is no yaw rate (a car without a gyro frame);
- hysteresis against flapping at a lane edge: the current target stays in the lane until it is
  ``HYSTERESIS_M`` beyond a boundary (``HYSTERESIS_UNSURE_M`` on a held or predicted lane);
  any other object must be ``ENTER_M`` inside it;
- the tracks' association over time is the radar's slot (its track id) confirmed by
  ``TrackTable``; a cut-in or a cut-out changes the target's slot, and the range tracker and
  the BSM match start again for the new object (``platoon.agent.core``).

The two baselines of Zhang et al., on the same tracks: the naive window
(``select_in_lane_target``: the nearest object within half a lane width straight ahead) and the
path predicted from the yaw rate (``select_on_predicted_path``), which is how a production
radar picks its own ACC target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

LANE_HALF_WIDTH_M = 1.75  # a 3.5 m lane


@dataclass(slots=True)
class RadarTrack:
    range_m: float
    angle_deg: float  # positive to the right (ESR convention)
    range_rate_mps: float
    status: int
    slot: int = 0  # the radar's track slot (frame 0x500 + slot): its id for the object
    range_accel_mps2: float = 0.0


TRACK_NONE, TRACK_NEW = 0, 1  # ESR track status: no target, a new object in the slot


@dataclass(slots=True)
class _Slot:
    t_s: float
    range_m: float
    range_rate_mps: float
    hits: int  # consecutive scans that agreed with this slot's object
    other: _Slot | None = None  # the last scan that did not: maybe another object
    emptied: bool = False  # a NONE frame for the slot since its object was last seen

    def agrees(self, t_s: float, range_m: float, range_rate_mps: float) -> bool:
        dt = t_s - self.t_s
        return (
            abs(range_m - (self.range_m + self.range_rate_mps * dt)) <= TrackTable.RANGE_GATE_M
            and abs(range_rate_mps - self.range_rate_mps) <= TrackTable.RATE_GATE_MPS
        )  # (False for a NaN)


class TrackTable:
    """The radar's tracks over time, as a production ACC keeps them before it picks a target:
    each slot's object must move as an object moves (range advanced by its range rate, the
    range rate by no more than a car can change it within a scan), and a new object is
    confirmed by a second scan that agrees with the first (M-of-N confirmation with M = N = 2)
    before it can become the target.

    A scan of a slot that disagrees with its object (a corrupted frame, or a bus that lies) is
    rejected and counted (``jumps``); the object keeps its state. A second such scan that agrees
    with the first is another object in the slot, confirmed by the two (a NEW status starts the
    slot afresh only where its object was not yet confirmed, or where a NONE frame since said
    the slot free; over a confirmed one, a NEW frame must agree like any other). A NONE frame
    does not forget the slot's object: one that goes on as it moved goes on confirmed (a lone
    NONE frame, forged or corrupted, does not drop the target), and one gone is not confirmed
    in any scan it is missing from.

    ``formed``: the first scan's objects are taken as confirmed (the simulator's formed start,
    where the car ahead is known to be there from the first instant); that scan only.
    """

    __slots__ = ("_formed", "_period_s", "_slots", "jumps")

    RANGE_GATE_M: Final = 2.0  # 16 sigma of the ESR's range noise (0.125 m)
    # A slot's object stays the same one across a missed (or rejected) scan: beyond this many
    # scan periods unseen, what comes next in the slot is new.
    FRESH_SCANS: Final = 2.5
    # 10 m/s^2 (more than a car can brake) over a 50 ms scan, plus 20 sigma of range-rate noise
    RATE_GATE_MPS: Final = 2.0

    def __init__(self, scan_period_s: float, formed: bool = False) -> None:
        self._period_s = scan_period_s
        self._formed = formed
        self._slots: dict[int, _Slot] = {}
        self.jumps = 0

    def scan(self, t_s: float, tracks: list[RadarTrack]) -> list[RadarTrack]:
        """Fold in a scan; returns its confirmed tracks (rejected frames left out)."""
        confirmed = []
        slots = self._slots
        fresh_s = self.FRESH_SCANS * self._period_s
        first = self._formed and not slots
        for tr in tracks:
            old = slots.get(tr.slot)
            if tr.status == TRACK_NONE:
                if old is not None:
                    old.emptied = True
                continue
            r, rr = tr.range_m, tr.range_rate_mps
            if old is not None and tr.status == TRACK_NEW and (old.hits < 2 or old.emptied):
                old = None  # a new object where an unconfirmed one was, or where none was said
            if old is not None:
                fresh = t_s - old.t_s <= fresh_s
                if fresh and old.agrees(t_s, r, rr):
                    old.t_s, old.range_m, old.range_rate_mps = t_s, r, rr
                    old.hits += 1
                    old.other = None
                    old.emptied = False
                    if old.hits >= 2:
                        confirmed.append(tr)
                    continue
                if fresh:  # a scan of the slot that does not move as its object
                    self.jumps += 1
                other = old.other  # the last one that did not: maybe another object
                if other is not None and t_s - other.t_s <= fresh_s and other.agrees(t_s, r, rr):
                    # Two scans of another object that agree with each other: it has the slot.
                    slots[tr.slot] = _Slot(t_s, r, rr, 2)
                    confirmed.append(tr)
                    continue
                if fresh:
                    old.other = _Slot(t_s, r, rr, 1)
                    continue
            slots[tr.slot] = _Slot(t_s, r, rr, 2 if first else 1)  # new, or not seen for long
            if first:
                confirmed.append(tr)
        if slots:
            # Only the start is formed: a table that empties later (a slot freed by a NONE
            # frame, true or forged) confirms what comes next by two scans, as ever.
            self._formed = False
        return confirmed


# ISO 15622's tightest curve class for ACC (curve capability class III: R >= 125 m): a
# predicted path is never bent harder, whatever the gyro says (a lying or failing gyro frame
# must not bend the path off a car straight ahead).
MAX_PATH_CURVATURE_PER_M = 1.0 / 125.0


def path_curvature(yaw_rate_radps: float, v_mps: float) -> float:
    """The path's curvature k = yaw rate / speed (0 below 1 m/s), within
    +-MAX_PATH_CURVATURE_PER_M."""
    if v_mps <= 1.0 or not math.isfinite(yaw_rate_radps):
        return 0.0
    k = yaw_rate_radps / v_mps
    lim = MAX_PATH_CURVATURE_PER_M
    return lim if k > lim else (-lim if k < -lim else k)


def cartesian(tr: RadarTrack) -> tuple[float, float]:
    """Eqs. (8-9): the track in the radar's axes, x forward, y to the left (the ESR's angle is
    positive to the right)."""
    a = math.radians(tr.angle_deg)
    return tr.range_m * math.cos(a), -tr.range_m * math.sin(a)


def select_on_predicted_path(
    tracks: list[RadarTrack], yaw_rate_radps: float, v_mps: float, lane_half_width_m: float
) -> RadarTrack | None:
    """Nearest track within half a lane width of the path the yaw rate predicts: a circle of
    curvature k = yaw rate / speed, y_path(x) = k x^2 / 2 (the radar's own ACC target)."""
    k = path_curvature(yaw_rate_radps, v_mps)
    best: RadarTrack | None = None
    best_x = math.inf
    for tr in tracks:
        if tr.status == 0:
            continue
        x, y = cartesian(tr)
        if abs(y - 0.5 * k * x * x) < lane_half_width_m and x < best_x:
            best, best_x = tr, x
    return best


def select_in_lane_target(tracks: list[RadarTrack], lane_half_width_m: float) -> RadarTrack | None:
    """The naive window: the nearest track (longitudinally) with |y| < half a lane width
    (eqs. 8-9), the predicted path of a car driving straight."""
    return select_on_predicted_path(tracks, 0.0, 0.0, lane_half_width_m)


@dataclass(slots=True)
class LaneLine:
    """One lane boundary as the camera reports it (paper eqs. 10-11, camera axes, y left)."""

    c0: float
    c1: float
    c2: float
    c3: float
    quality: int  # 0-3; 2-3 good (facts.md)
    view_range_m: float

    def y(self, x_m: float) -> float:
        return self.c0 + x_m * (self.c1 + x_m * (self.c2 + x_m * self.c3))


QUALITY_MIN = 2
LANE_MIN_M, LANE_MAX_M = 2.5, 5.0  # a lane's width, as roads are built (3-3.75 m mostly)
HOLD_S = 1.0  # both lines gone: the last pair seen is used this long (moved by the car's motion)
# Hysteresis at the lane's edge: another object enters the lane ENTER_M inside a boundary, the
# current target leaves it HYSTERESIS_M beyond one, or HYSTERESIS_UNSURE_M where the lane is
# only held or predicted (no line seen: a lane less sure than the radar's sight of the car).
ENTER_M = 0.1
HYSTERESIS_M = 0.15
HYSTERESIS_UNSURE_M = 0.6

# Where the lane came from at a scan (``LaneModel.source``).
LANES_SEEN, LANES_SYNTHETIC, LANES_HELD, LANES_PATH = 0, 1, 2, 3


class LaneModel:
    """The own lane's boundaries in the camera's axes, from the camera's newest lines, with the
    fallbacks of the module docstring. ``update`` with each camera frame, ``motion`` every
    control cycle with the own speed and yaw rate."""

    __slots__ = (
        "_half", "_held", "_left", "_right", "_since_s", "_travel_m", "_turn_rad", "_width",
        "source",
    )  # fmt: skip

    def __init__(self, lane_width_m: float) -> None:
        self._width = lane_width_m
        self._half = 0.5 * lane_width_m
        self._left: LaneLine | None = None
        self._right: LaneLine | None = None
        self._held: tuple[LaneLine, LaneLine] | None = None
        self._since_s = math.inf  # since the held pair was seen
        self._travel_m = 0.0  # ... and how far the car went and turned since
        self._turn_rad = 0.0
        self.source = LANES_PATH

    def update(self, left: LaneLine, right: LaneLine) -> None:
        """A camera frame's lines. A line counts if its quality is good and it lies on its side
        of the car within a lane's width or so; a pair, if it is a lane (2.5-5 m wide): lines
        that could be no lane the car is in (a lying frame, a misread) are not believed."""
        ok_l = left.quality >= QUALITY_MIN and 0.0 < left.c0 < LANE_MAX_M
        ok_r = right.quality >= QUALITY_MIN and -LANE_MAX_M < right.c0 < 0.0
        if ok_l and ok_r and not LANE_MIN_M <= left.c0 - right.c0 <= LANE_MAX_M:
            ok_l = ok_r = False
        self._left = left if ok_l else None
        self._right = right if ok_r else None
        if ok_l and ok_r:
            self._held = (left, right)
            self._since_s = 0.0
            self._travel_m = self._turn_rad = 0.0

    def motion(self, dt_s: float, v_mps: float, yaw_rate_radps: float) -> None:
        self._since_s += dt_s
        self._travel_m += v_mps * dt_s
        self._turn_rad += yaw_rate_radps * dt_s

    def boundaries(
        self, yaw_rate_radps: float, v_mps: float
    ) -> tuple[LaneLine, LaneLine, float, float]:
        """(left, right, travel, turn): the lines to evaluate, and the car's travel (m) and
        turn (rad) since they were seen, for ``bounds``."""
        left, right = self._left, self._right
        w = self._width
        if left is not None and right is not None:
            self.source = LANES_SEEN
            return left, right, 0.0, 0.0
        if left is not None:
            self.source = LANES_SYNTHETIC
            return left, LaneLine(left.c0 - w, left.c1, left.c2, left.c3, 3, 0.0), 0.0, 0.0
        if right is not None:
            self.source = LANES_SYNTHETIC
            return LaneLine(right.c0 + w, right.c1, right.c2, right.c3, 3, 0.0), right, 0.0, 0.0
        if self._held is not None and self._since_s <= HOLD_S:
            self.source = LANES_HELD
            return self._held[0], self._held[1], self._travel_m, self._turn_rad
        self.source = LANES_PATH
        k = 0.5 * path_curvature(yaw_rate_radps, v_mps)
        half = self._half
        return LaneLine(half, 0.0, k, 0.0, 3, 0.0), LaneLine(-half, 0.0, k, 0.0, 3, 0.0), 0.0, 0.0


class LateralFilter:
    """Each track's lateral position (y, to the left), smoothed over the scans by an alpha-beta
    filter (position and lateral rate: no lag on a steady lane change). The radar's angle noise
    (0.5 deg in the mid beam) is 0.15 m of lateral noise at 17 m, as much as the hysteresis: the
    raw angle flaps a car that crosses a line in and out for several scans.

        predict  y' = y + v T;  update  y = y' + alpha (z - y'),  v = v + beta (z - y') / T

    A slot's first scan, a NEW status or a jump beyond ``GATE_M`` starts it afresh."""

    __slots__ = ("_period", "_state")

    # noise to about 0.6 sigma; a 1.6 m/s lane change followed
    ALPHA: Final = 0.5
    BETA: Final = 0.2
    GATE_M: Final = 1.5

    def __init__(self, scan_period_s: float) -> None:
        self._period = scan_period_s
        self._state: dict[int, tuple[float, float]] = {}

    def scan(self, tracks: list[RadarTrack]) -> dict[int, float]:
        """The smoothed y of each track of this scan, by slot (slots not in it are dropped)."""
        old, T = self._state, self._period
        new: dict[int, tuple[float, float]] = {}
        for tr in tracks:
            if tr.status == 0:
                continue
            z = cartesian(tr)[1]
            prev = old.get(tr.slot)
            if prev is None or tr.status == 1:
                new[tr.slot] = (z, 0.0)
                continue
            y, v = prev
            pred = y + v * T
            r = z - pred
            if abs(r) > self.GATE_M:
                new[tr.slot] = (z, 0.0)
                continue
            new[tr.slot] = (pred + self.ALPHA * r, v + self.BETA * r / T)
        self._state = new
        return {slot: y for slot, (y, _) in new.items()}


def select_target(
    tracks: list[RadarTrack],
    left: LaneLine,
    right: LaneLine,
    camera_dx_m: float,
    current_slot: int | None,
    travel_m: float = 0.0,
    turn_rad: float = 0.0,
    unsure: bool = False,
    lateral: dict[int, float] | None = None,
) -> RadarTrack | None:
    """The nearest in-lane track (eqs. 8-16; module docstring): with the lines seen
    ``travel_m`` and ``turn_rad`` ago, a point now at (x, y) lay at (x + travel, y + turn x)
    in their axes (small angles). ``current_slot``: the target's, which keeps it
    ``HYSTERESIS_M`` beyond the boundaries (``HYSTERESIS_UNSURE_M`` if ``unsure``: the lane is
    held or predicted); another track must be ``ENTER_M`` inside. ``lateral``: the tracks'
    smoothed y by slot (``LateralFilter``) in place of each scan's own."""
    keep = HYSTERESIS_UNSURE_M if unsure else HYSTERESIS_M
    best: RadarTrack | None = None
    best_x = math.inf
    for tr in tracks:
        if tr.status == 0:
            continue
        x, y = cartesian(tr)  # (8-9), y to the left
        if lateral is not None:
            y = lateral.get(tr.slot, y)
        xc = x + camera_dx_m  # (12); y unchanged (13)
        xl = xc + travel_m
        yl = y + turn_rad * xc
        lb = left.y(xl)  # (14)
        rb = right.y(xl)  # (15)
        m = keep if tr.slot == current_slot else -ENTER_M
        if rb - m < yl < lb + m and x < best_x:  # (16)
            best, best_x = tr, x
    return best


def _white_jerk_q(dt: float, jerk: float, accel_sigma: float) -> tuple[float, ...]:
    """Process noise over dt for state [r, r_dot, a_t], as (q00, q01, q02, q11, q12, q22):
    white jerk of the target (spectral density jerk^2) and white noise on the own acceleration
    (the known input)."""
    qj, qa = jerk * jerk, accel_sigma * accel_sigma
    return (
        qj * dt**5 / 20 + qa * dt**4 / 4,
        qj * dt**4 / 8 + qa * dt**3 / 2,
        qj * dt**3 / 6,
        qj * dt**3 / 3 + qa * dt**2,
        qj * dt**2 / 2,
        qj * dt,
    )


class _Model:
    """One Kalman filter of the IMM: state and symmetric covariance, as plain floats (this
    runs for every car at the control rate; numpy's per-call cost is larger than the sums)."""

    __slots__ = ("at", "p00", "p01", "p02", "p11", "p12", "p22", "q", "r", "rd")

    def __init__(self, q: tuple[float, ...]) -> None:
        self.q = q  # process noise of one control step
        self.r = self.rd = self.at = 0.0
        self.p00 = self.p11 = self.p22 = 1.0
        self.p01 = self.p02 = self.p12 = 0.0

    def start(self, r: float, rd: float, at: float, var: tuple[float, float, float]) -> None:
        self.r, self.rd, self.at = r, rd, at
        self.p00, self.p11, self.p22 = var
        self.p01 = self.p02 = self.p12 = 0.0

    def propagate(self, n: int, dt: float) -> None:
        """P <- F^n P F^n' + sum of the n steps' noise (the state moves every step; the
        covariance only when it is needed)."""
        t, c = dt, 0.5 * dt * dt
        q0, q1, q2, q3, q4, q5 = self.q
        p00, p01, p02, p11, p12, p22 = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        for _ in range(n):  # n is the steps since a scan: a handful
            # A = F P
            a00 = p00 + t * p01 + c * p02
            a01 = p01 + t * p11 + c * p12
            a02 = p02 + t * p12 + c * p22
            a11 = p11 + t * p12
            a12 = p12 + t * p22
            a22 = p22
            # P = A F' + Q
            p00 = a00 + t * a01 + c * a02 + q0
            p01 = a01 + t * a02 + q1
            p02 = a02 + q2
            p11 = a11 + t * a12 + q3
            p12 = a12 + q4
            p22 = a22 + q5
        self.p00, self.p01, self.p02, self.p11, self.p12, self.p22 = p00, p01, p02, p11, p12, p22

    def update(self, z0: float, z1: float, r0: float, r1: float) -> float:
        """Range and range-rate measurement; returns its log-likelihood."""
        s00, s01, s11 = self.p00 + r0, self.p01, self.p11 + r1
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det  # S^-1
        v0, v1 = z0 - self.r, z1 - self.rd
        # M = P H' (rows: r, rd, at; columns: the two measurements)
        m00, m01 = self.p00, self.p01
        m10, m11 = self.p01, self.p11
        m20, m21 = self.p02, self.p12
        k00, k01 = m00 * i00 + m01 * i01, m00 * i01 + m01 * i11
        k10, k11 = m10 * i00 + m11 * i01, m10 * i01 + m11 * i11
        k20, k21 = m20 * i00 + m21 * i01, m20 * i01 + m21 * i11
        self.r += k00 * v0 + k01 * v1
        self.rd += k10 * v0 + k11 * v1
        self.at += k20 * v0 + k21 * v1
        # P - K S K' = P - K M' (symmetric: K M'_ik = M_i S^-1 M_k')
        self.p00 -= k00 * m00 + k01 * m01
        self.p01 -= k00 * m10 + k01 * m11
        self.p02 -= k00 * m20 + k01 * m21
        self.p11 -= k10 * m10 + k11 * m11
        self.p12 -= k10 * m20 + k11 * m21
        self.p22 -= k20 * m20 + k21 * m21
        nis = v0 * (i00 * v0 + i01 * v1) + v1 * (i01 * v0 + i11 * v1)
        return -0.5 * nis - math.log(2.0 * math.pi * math.sqrt(det))

    def update_rate(self, z: float, var: float) -> None:
        s = self.p11 + var
        k0, k1, k2 = self.p01 / s, self.p11 / s, self.p12 / s
        v = z - self.rd
        self.r += k0 * v
        self.rd += k1 * v
        self.at += k2 * v
        m0, m1, m2 = self.p01, self.p11, self.p12
        self.p00 -= k0 * m0
        self.p01 -= k0 * m1
        self.p02 -= k0 * m2
        self.p11 -= k1 * m1
        self.p12 -= k1 * m2
        self.p22 -= k2 * m2

    def healthy(self) -> bool:
        return (
            self.p00 > 0.0 and self.p11 > 0.0 and self.p22 > 0.0
            and math.isfinite(self.r + self.rd + self.at)
        )  # fmt: skip


class TargetTracker:
    """The in-lane target's range, range rate and acceleration, filtered as a production ACC
    filters them: an interacting-multiple-model (IMM) Kalman filter (Bar-Shalom, Li and
    Kirubarajan, "Estimation with Applications to Tracking and Navigation", ch. 11), with the
    own acceleration as a known input.

        state   s = [r, r_dot, a_t]     range (m), range rate (m/s), target's acceleration
        predict r += r_dot dt + (a_t - a_own) dt^2/2,  r_dot += (a_t - a_own) dt,  a_t const
        models  "cruise": the target's acceleration barely changes (white jerk ``jerk_low``);
                "manoeuvre": it changes fast (``jerk_high``). Markov switching between them
                at every scan (``SWITCH``); each model's likelihood of the scan weighs it.
        measure z = [r, r_dot] from each radar scan, R = diag(sigma_r^2, sigma_rdot^2) plus the
                DBC's quantisation (step^2/12)

    One model alone cannot do both jobs: tuned for a car cruising behind another (low process
    noise) it lags a braking target by metres; tuned for braking it passes the range rate's
    noise (0.06 m/s) on to the spacing law's derivative term, where kD = 2.5 makes it
    0.1 m/s^2 of jitter. The IMM runs the two and mixes them by how well each explains the
    scans.

    ``predict`` runs every control cycle, ``update`` with each scan of the target; a scan whose
    range is far from the prediction (a different object: a cut-in, a lost and found target)
    restarts the filter there. Without filtering (``raw``) the newest scan is extrapolated with
    its range rate, as before the filter existed.
    """

    __slots__ = (
        "_dt", "_half", "_m", "_mu0", "_n", "_r0", "_r1", "_raw", "_since_scan_s", "restarts",
        "valid",
    )  # fmt: skip

    # a scan farther than this (and 5 sigma) from the prediction: another object
    GATE_M: Final = 3.0
    # P(model j at the next scan | model i now), i, j = cruise, manoeuvre (per 50 ms scan).
    SWITCH: Final = ((0.9995, 0.0005), (0.02, 0.98))

    def __init__(
        self,
        dt_s: float,
        range_sigma_m: float,
        range_rate_sigma_mps: float,
        jerk_low_mps3: float,
        jerk_high_mps3: float,
        accel_sigma_mps2: float,
        raw: bool = False,
    ) -> None:
        self._raw = raw
        self._dt = dt_s
        self._half = 0.5 * dt_s * dt_s  # (predict's, for the usual dt: the same product)
        self._m = (
            _Model(_white_jerk_q(dt_s, jerk_low_mps3, accel_sigma_mps2)),
            _Model(_white_jerk_q(dt_s, jerk_high_mps3, accel_sigma_mps2)),
        )
        # + the DBC's quantisation of range (0.1 m) and range rate (0.01 m/s)
        self._r0 = range_sigma_m**2 + 0.1**2 / 12
        self._r1 = range_rate_sigma_mps**2 + 0.01**2 / 12
        self._mu0 = 0.5  # probability of the cruise model (the manoeuvre's is 1 - mu0)
        self._n = 0  # control steps since the covariances were last propagated
        self._since_scan_s = 0.0
        self.restarts = 0  # how often the track started afresh (a new object, or after none)
        self.valid = False

    @property
    def manoeuvre_probability(self) -> float:
        return 1.0 - self._mu0

    def reset(self) -> None:
        self.valid = False

    @property
    def since_update_s(self) -> float:
        """Time since the last scan folded in (the tracker coasts meanwhile); inf if none."""
        return self._since_scan_s if self.valid else math.inf

    def _start(
        self, range_m: float, range_rate_mps: float, a_own_mps2: float, new: bool = True
    ) -> None:
        """The track from this scan alone; ``new``: of another object (counted in restarts)."""
        var = (self._r0, self._r1, 1.0)
        for m in self._m:
            m.start(range_m, range_rate_mps, a_own_mps2, var)
        self._mu0 = 0.5
        self._n = 0
        self._since_scan_s = 0.0
        if new:
            self.restarts += 1
        self.valid = True

    def predict(self, a_own_mps2: float, dt_s: float) -> None:
        """Advance one control cycle of dt_s with the own acceleration (m/s^2) as input."""
        if not self.valid:
            return
        self._since_scan_s += dt_s
        if self._raw:
            return
        half = self._half if dt_s == self._dt else 0.5 * dt_s * dt_s
        a, b = self._m
        rel = a.at - a_own_mps2
        a.r += a.rd * dt_s + rel * half
        a.rd += rel * dt_s
        rel = b.at - a_own_mps2
        b.r += b.rd * dt_s + rel * half
        b.rd += rel * dt_s
        self._n += 1

    def _propagate(self) -> None:
        if self._n:
            for m in self._m:
                m.propagate(self._n, self._dt)
            self._n = 0

    def update(self, range_m: float, range_rate_mps: float, a_own_mps2: float) -> None:
        """Fold in one radar scan of the target."""
        if not self.valid:
            self._start(range_m, range_rate_mps, a_own_mps2)
            return
        self._propagate()
        cruise, manoeuvre = self._m
        gate = (
            self.GATE_M if self._raw else max(self.GATE_M, 5.0 * math.sqrt(cruise.p00 + self._r0))
        )
        same = abs(range_m - self.extrapolated()[0]) <= gate  # (False for NaN too)
        if self._raw or not same:  # raw: the scan as it is; beyond the gate: another object
            self._start(range_m, range_rate_mps, a_own_mps2, new=not same)
            return
        ll0 = cruise.update(range_m, range_rate_mps, self._r0, self._r1)
        ll1 = manoeuvre.update(range_m, range_rate_mps, self._r0, self._r1)
        # Model probabilities (the prior is the mixing's prediction after the last scan), from
        # the log-likelihoods: a scan both models find unlikely still weighs them right.
        mu0 = self._mu0
        if 0.0 < mu0 < 1.0 and math.isfinite(ll0 + ll1):
            d = math.log(1.0 - mu0) + ll1 - math.log(mu0) - ll0  # log(post1 / post0)
            self._mu0 = 1.0 / (1.0 + math.exp(d)) if d < 700.0 else 0.0
        self._mix()
        self._since_scan_s = 0.0
        if not (cruise.healthy() and manoeuvre.healthy()):
            self._start(range_m, range_rate_mps, a_own_mps2)  # never pass a NaN on

    def _mix(self) -> None:
        """IMM interaction: each model restarts from the mixture the switching predicts."""
        mu0 = self._mu0
        mu1 = 1.0 - mu0
        (s00, s01), (s10, s11) = self.SWITCH
        c0 = s00 * mu0 + s10 * mu1
        c1 = s01 * mu0 + s11 * mu1
        a, b = self._m
        ar, ard, aat = a.r, a.rd, a.at
        a00, a01, a02, a11, a12, a22 = a.p00, a.p01, a.p02, a.p11, a.p12, a.p22
        br, brd, bat = b.r, b.rd, b.at
        b00, b01, b02, b11, b12, b22 = b.p00, b.p01, b.p02, b.p11, b.p12, b.p22
        for m, sw, cj in ((a, s00, c0), (b, s01, c1)):
            w0 = sw * mu0 / cj if cj > 0.0 else 0.5  # weight of the cruise model's estimate
            w1 = 1.0 - w0
            x0 = w0 * ar + w1 * br
            x1 = w0 * ard + w1 * brd
            x2 = w0 * aat + w1 * bat
            d0, d1, d2 = ar - x0, ard - x1, aat - x2  # each model's spread about the mixture
            e0, e1, e2 = br - x0, brd - x1, bat - x2
            m.r, m.rd, m.at = x0, x1, x2
            m.p00 = w0 * (a00 + d0 * d0) + w1 * (b00 + e0 * e0)
            m.p01 = w0 * (a01 + d0 * d1) + w1 * (b01 + e0 * e1)
            m.p02 = w0 * (a02 + d0 * d2) + w1 * (b02 + e0 * e2)
            m.p11 = w0 * (a11 + d1 * d1) + w1 * (b11 + e1 * e1)
            m.p12 = w0 * (a12 + d1 * d2) + w1 * (b12 + e1 * e2)
            m.p22 = w0 * (a22 + d2 * d2) + w1 * (b22 + e2 * e2)
        self._mu0 = c0

    def update_range_rate(self, range_rate_mps: float, sigma_mps: float) -> None:
        """Fold an independent measurement of the range rate (the V2V relative speed) into the
        cruising model only: it is exact while the target cruises, and the radar's scans alone
        decide whether it manoeuvres (a delayed message must never mask a braking target)."""
        if self._raw or not self.valid:
            return
        self._propagate()
        self._m[0].update_rate(range_rate_mps, sigma_mps * sigma_mps)

    @property
    def target_accel_mps2(self) -> float | None:
        """The target's own acceleration as the filter estimates it (the models' mixture); None
        without filtering (``raw``: scans as they come carry no estimate) or without a track."""
        if self._raw or not self.valid:
            return None
        a, b = self._m
        mu = self._mu0
        return mu * a.at + (1.0 - mu) * b.at

    def extrapolated(self) -> tuple[float, float]:
        """(gap, range rate) now: the filter's state, or the newest scan moved on by its range
        rate (``raw``)."""
        a, b = self._m
        if self._raw:
            return a.r + a.rd * self._since_scan_s, a.rd
        mu = self._mu0
        return mu * a.r + (1.0 - mu) * b.r, mu * a.rd + (1.0 - mu) * b.rd
