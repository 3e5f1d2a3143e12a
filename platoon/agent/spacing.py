"""Constant time-headway spacing policy (paper eqs. 1-3): the one place the law is written.

    gap          = x_pred - x_own - l_pred                 (1)
    gap_desired  = standstill + h v_own                    (2)
    e            = gap - gap_desired                       (3)

``gap`` is rear bumper of the predecessor to front bumper of the host (positions are front
bumpers). The controller, the simulator's world, the metrics and the run folders all call these
functions; they take floats or numpy arrays alike (plain arithmetic), so a whole trace goes
through the same law as one control step.

Time gaps are only meaningful while moving; they are counted from TIME_GAP_MIN_SPEED_MPS
(DESIGN.md): ``time_gap_s`` = gap / v, the paper's plotted time headway (gap - standstill) / v,
and the time-gap error e / v (the time gap minus the policy's own, (standstill + h v) / v).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

TIME_GAP_MIN_SPEED_MPS = 2.0  # below this the time gap gap/v is not counted (DESIGN.md)
# In a recorded trace a closing speed at or below this is not closing: float rounding between
# two equal speeds is not an approach (it would read as a time to collision of ~1e13 s).
TRACE_MIN_CLOSING_MPS = 1e-6

F = TypeVar("F", float, np.ndarray)


def gap_m(x_pred_m: F, x_own_m: F, length_pred_m: float) -> F:
    """Eq. (1): bumper-to-bumper distance to the predecessor."""
    return x_pred_m - x_own_m - length_pred_m  # type: ignore[no-any-return]  # ndarray - ndarray


def desired_gap_m(v_own_mps: F, headway_s: float, standstill_m: float) -> F:
    """Eq. (2): constant time-headway policy."""
    return standstill_m + headway_s * v_own_mps


def spacing_error_m(gap: F, v_own_mps: F, headway_s: float, standstill_m: float) -> F:
    """Eq. (3): positive when the host is farther back than the policy asks."""
    return gap - (standstill_m + headway_s * v_own_mps)


def spacing_error_rate_mps(range_rate_mps: F, a_own_mps2: F, headway_s: float) -> F:
    """de/dt = (v_pred - v_own) - h a_own, the derivative of eq. (3) from measurable signals."""
    return range_rate_mps - headway_s * a_own_mps2


def time_gap_s(gap: float, v_own_mps: float) -> float | None:
    """gap / v, or None below TIME_GAP_MIN_SPEED_MPS."""
    if v_own_mps < TIME_GAP_MIN_SPEED_MPS:
        return None
    return gap / v_own_mps


def time_headway_s(gap: float, v_own_mps: float, standstill_m: float) -> float | None:
    """The paper's plotted time headway (gap - standstill) / v (``time_headways_s`` for one
    sample), or None below TIME_GAP_MIN_SPEED_MPS."""
    if v_own_mps < TIME_GAP_MIN_SPEED_MPS:
        return None
    return (gap - standstill_m) / v_own_mps


def time_to_collision_s(gap: float, v_own_mps: float, v_pred_mps: float) -> float | None:
    """gap / (v_own - v_pred) while closing in on the predecessor, None while not closing."""
    closing = v_own_mps - v_pred_mps
    if closing <= 0.0:
        return None
    return gap / closing


def times_to_collision_s(
    gap: np.ndarray, v_own_mps: np.ndarray, v_pred_mps: np.ndarray, min_closing_mps: float = 0.0
) -> np.ndarray:
    """``time_to_collision_s`` over arrays: gap / (v_own - v_pred) where the closing speed is
    above ``min_closing_mps`` (a trace's: TRACE_MIN_CLOSING_MPS), NaN elsewhere."""
    closing = v_own_mps - v_pred_mps
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(closing > min_closing_mps, gap / closing, np.nan)


def _moving(v: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.where(v >= TIME_GAP_MIN_SPEED_MPS, values, np.nan)


def time_gaps_s(gap: np.ndarray, v_own_mps: np.ndarray) -> np.ndarray:
    """``time_gap_s`` over arrays: gap / v, NaN below TIME_GAP_MIN_SPEED_MPS."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _moving(v_own_mps, gap / v_own_mps)


def time_headways_s(gap: np.ndarray, v_own_mps: np.ndarray, standstill_m: float) -> np.ndarray:
    """The paper's plotted time headway: the part of the gap the headway term sets, over v,
    (gap - standstill) / v; NaN below TIME_GAP_MIN_SPEED_MPS. Equal to h when e = 0."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _moving(v_own_mps, (gap - standstill_m) / v_own_mps)


def time_gap_errors_s(e_m: np.ndarray, v_own_mps: np.ndarray) -> np.ndarray:
    """e / v: the time gap minus the policy's desired time gap; NaN below the minimum speed."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _moving(v_own_mps, e_m / v_own_mps)


class GapProfile:
    """The room over the policy's gap that a maneuver has a car hold (a gap opened for a
    joiner, the excess a car closes after a join at the tail or behind a car that left),
    moved towards its order at most at ``rate_mps`` with at most ``accel_mps2`` of change in
    that rate, and arriving with none: the reference the spacing law tracks (the spacing
    error is taken from it and the error's rate from its rate), so that opening and closing
    keep a comfort acceleration however large the room.

    Per step: the rate wanted is sign(d) min(rate, sqrt(2 accel |d|)) for the distance d
    still to go (the fastest that can still stop at the order; in whole steps, less half a
    step's change), and the rate moves towards it by at most accel dt."""

    __slots__ = ("_a", "_r", "extra_m", "rate_mps")

    def __init__(self, rate_mps: float, accel_mps2: float) -> None:
        self._r = rate_mps
        self._a = accel_mps2
        self.extra_m = 0.0
        self.rate_mps = 0.0

    def reset(self, extra_m: float, rate_mps: float) -> None:
        """Start from the room the car has now and the rate at which it changes (so that the
        spacing error and its rate start at zero: no step in the command)."""
        self.extra_m = extra_m
        self.rate_mps = max(-self._r, min(self._r, rate_mps))

    def step(self, order_m: float, dt_s: float) -> None:
        d = order_m - self.extra_m
        dv = self._a * dt_s
        # The rate that can still stop at the order in whole steps of dv (the continuous
        # sqrt(2 a d) less half a step's change: it arrives, with no tail).
        h = 0.5 * dv
        want = min(self._r, (h * h + 2.0 * self._a * abs(d)) ** 0.5 - h)
        want = want if d >= 0.0 else -want
        r0 = self.rate_mps
        if abs(d) <= abs(r0) * dt_s + 1e-12 and abs(r0) <= dv:  # arrives within this step
            self.extra_m, self.rate_mps = order_m, 0.0
            return
        r = min(want, r0 + dv) if want > r0 else max(want, r0 - dv)
        self.rate_mps = r
        self.extra_m += r * dt_s
