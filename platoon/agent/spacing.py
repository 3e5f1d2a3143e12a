"""Constant time-headway spacing policy (paper eqs. 1-3).

    gap          = x_pred - x_own - l_pred                 (1)
    gap_desired  = standstill + h v_own                    (2)
    e            = gap - gap_desired                       (3)

``gap`` is rear bumper of the predecessor to front bumper of the host (positions are front
bumpers). The time gap gap / v is only meaningful while moving; it is counted from 2 m/s.
"""

from __future__ import annotations

TIME_GAP_MIN_SPEED_MPS = 2.0  # below this the time gap gap/v is not counted (DESIGN.md)


def gap_m(x_pred_m: float, x_own_m: float, length_pred_m: float) -> float:
    """Eq. (1): bumper-to-bumper distance to the predecessor."""
    return x_pred_m - x_own_m - length_pred_m


def desired_gap_m(v_own_mps: float, headway_s: float, standstill_m: float) -> float:
    """Eq. (2): constant time-headway policy."""
    return standstill_m + headway_s * v_own_mps


def spacing_error_m(gap: float, v_own_mps: float, headway_s: float, standstill_m: float) -> float:
    """Eq. (3): positive when the host is farther back than the policy asks."""
    return gap - (standstill_m + headway_s * v_own_mps)


def spacing_error_rate_mps(range_rate_mps: float, a_own_mps2: float, headway_s: float) -> float:
    """de/dt = (v_pred - v_own) - h a_own, the derivative of eq. (3) from measurable signals."""
    return range_rate_mps - headway_s * a_own_mps2


def time_gap_s(gap: float, v_own_mps: float) -> float | None:
    """gap / v, or None below TIME_GAP_MIN_SPEED_MPS."""
    if v_own_mps < TIME_GAP_MIN_SPEED_MPS:
        return None
    return gap / v_own_mps
