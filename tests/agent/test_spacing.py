"""Spacing policy, paper eqs. 1-3."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from platoon.agent.spacing import (
    desired_gap_m,
    gap_m,
    spacing_error_m,
    spacing_error_rate_mps,
    time_gap_s,
)


def test_equations_by_hand() -> None:
    # x1 = 50 m, x2 = 30 m, l = 4.87 m -> gap 15.13 m; v = 10 m/s, h = 0.6 s, s0 = 2 m -> 8 m
    g = gap_m(50.0, 30.0, 4.87)
    assert g == pytest.approx(15.13)
    assert desired_gap_m(10.0, 0.6, 2.0) == pytest.approx(8.0)
    assert spacing_error_m(g, 10.0, 0.6, 2.0) == pytest.approx(7.13)
    assert time_gap_s(g, 10.0) == pytest.approx(1.513)
    assert time_gap_s(g, 1.9) is None


@given(st.floats(0, 60), st.floats(0.1, 3.0), st.floats(0, 10), st.floats(-5, 5), st.floats(-9, 4))
def test_error_rate_is_the_derivative_of_the_error(v, h, s0, dv, a) -> None:
    """d/dt e(gap, v) with d gap/dt = dv, dv_own/dt = a, by a central difference."""
    eps = 1e-4
    g = 30.0
    e_plus = spacing_error_m(g + dv * eps, v + a * eps, h, s0)
    e_minus = spacing_error_m(g - dv * eps, v - a * eps, h, s0)
    assert (e_plus - e_minus) / (2 * eps) == pytest.approx(
        spacing_error_rate_mps(dv, a, h), abs=1e-6
    )
