"""``spacing.GapProfile``: the room a maneuver orders, moved at bounded rate and acceleration,
against the closed form of a rest-to-rest move (a triangle or a trapezoid in rate)."""

from __future__ import annotations

import math

import pytest

from platoon.agent.spacing import GapProfile

DT = 0.01


def move(d: float, rate: float, accel: float, start: float = 0.0) -> tuple[float, float, float]:
    """(time to arrive, greatest rate, greatest change of rate per second) from start to d."""
    p = GapProfile(rate, accel)
    p.reset(start, 0.0)
    t, peak, jump, last = 0.0, 0.0, 0.0, 0.0
    while p.extra_m != d:
        p.step(d, DT)
        t += DT
        peak = max(peak, abs(p.rate_mps))
        jump = max(jump, abs(p.rate_mps - last) / DT)
        last = p.rate_mps
        assert t < 100.0
    return t, peak, jump


@pytest.mark.parametrize(
    ("d", "rate", "accel"), [(21.87, 8.0, 1.0), (133.0, 8.0, 1.0), (5.0, 2.0, 0.5)]
)
def test_a_move_takes_the_closed_form_time_within_its_limits(
    d: float, rate: float, accel: float
) -> None:
    """Rest to rest over d: 2 sqrt(d / a) when the rate limit is not reached (d < r^2 / a),
    else d / r + r / a; the rate never above r, its change never above a."""
    t, peak, jump = move(d, rate, accel)
    closed = 2.0 * math.sqrt(d / accel) if d < rate * rate / accel else d / rate + rate / accel
    assert t == pytest.approx(closed, abs=0.1), (t, closed)
    assert peak <= rate + 1e-9 and jump <= accel + 1e-6


def test_closing_goes_the_other_way_and_arrives_at_zero() -> None:
    t, peak, _ = move(0.0, 8.0, 1.0, start=30.0)
    assert t == pytest.approx(2.0 * math.sqrt(30.0), abs=0.1) and peak <= 8.0


def test_a_reset_starts_from_the_rate_it_is_given() -> None:
    """A car closing at 4 m/s when the order comes keeps closing (no step in the rate)."""
    p = GapProfile(8.0, 1.0)
    p.reset(100.0, -4.0)
    p.step(0.0, DT)
    assert -4.0 - 1.0 * DT - 1e-9 <= p.rate_mps <= -4.0
