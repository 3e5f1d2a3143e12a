"""Spacing policy, paper eqs. 1-3."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from platoon.agent.spacing import (
    TRACE_MIN_CLOSING_MPS,
    desired_gap_m,
    gap_m,
    spacing_error_m,
    spacing_error_rate_mps,
    time_gap_errors_s,
    time_gap_s,
    time_gaps_s,
    time_headways_s,
    time_to_collision_s,
    times_to_collision_s,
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


@given(st.floats(0, 60), st.floats(0.1, 3.0), st.floats(0, 10), st.floats(-5, 5))
def test_arrays_follow_the_same_law_as_floats(v, h, s0, e) -> None:
    """The run folders and metrics pass whole traces through the functions the controller calls
    on one step: a trace of one step gives the same numbers."""
    gap = desired_gap_m(v, h, s0) + e
    assert spacing_error_m(np.array([gap]), np.array([v]), h, s0)[0] == pytest.approx(
        spacing_error_m(gap, v, h, s0), abs=1e-9
    )
    tg = time_gaps_s(np.array([gap]), np.array([v]))[0]
    scalar = time_gap_s(gap, v)
    assert (np.isnan(tg) and scalar is None) or tg == pytest.approx(scalar)


@given(st.floats(0, 200), st.floats(0, 60), st.floats(0, 60))
def test_ttc_over_arrays_is_the_scalar_law(gap, v_own, v_pred) -> None:
    """The recording's and the summary's TTC over a trace is the AEB's and the dashboard's for
    one sample, to the bit (NaN where that is None), with the trace's closing-speed floor."""
    ttc = times_to_collision_s(np.array([gap]), np.array([v_own]), np.array([v_pred]))[0]
    scalar = time_to_collision_s(gap, v_own, v_pred)
    assert (np.isnan(ttc) and scalar is None) or ttc == scalar
    floored = times_to_collision_s(
        np.array([gap]), np.array([v_own]), np.array([v_pred]), TRACE_MIN_CLOSING_MPS
    )[0]
    assert np.isnan(floored) == (v_own - v_pred <= TRACE_MIN_CLOSING_MPS)


@given(st.floats(2.0, 60), st.floats(0.1, 3.0), st.floats(0, 10))
def test_on_the_policy_the_time_headway_is_h_and_the_errors_zero(v, h, s0) -> None:
    """The paper's plotted time headway (gap - s0)/v is h exactly when e = 0, whatever the
    standstill distance (it used to be written with s0 = 2 m in the run folders)."""
    gap = np.array([desired_gap_m(v, h, s0)])
    vv = np.array([v])
    assert time_headways_s(gap, vv, s0)[0] == pytest.approx(h)
    e = spacing_error_m(gap, vv, h, s0)
    assert time_gap_errors_s(e, vv)[0] == pytest.approx(0.0, abs=1e-9)


def test_time_gaps_are_not_counted_below_2_mps() -> None:
    v = np.array([0.0, 1.99, 2.0, 10.0])
    gap = np.array([2.0, 3.0, 4.0, 8.0])
    assert np.isnan(time_gaps_s(gap, v)[:2]).all()
    assert time_gaps_s(gap, v)[2:].tolist() == [2.0, 0.8]
    assert np.isnan(time_headways_s(gap, v, 2.0)[:2]).all()


def test_run_folder_time_headway_uses_the_runs_standstill_distance() -> None:
    """artifacts.trace_series: a follower exactly on the policy with s0 = 3.5 m plots h."""
    from platoon.sim.outputs.artifacts import trace_series
    from platoon.sim.outputs.result import Trace

    v = np.full((3, 2), 20.0)
    x = np.zeros((3, 2))
    x[:, 1] = -(3.5 + 0.6 * 20.0 + 4.87)
    gap = np.full((3, 2), np.nan)
    gap[:, 1] = x[:, 0] - x[:, 1] - 4.87
    z = np.zeros((3, 2))
    tr = Trace(np.arange(3) * 0.01, x, v, z, z, z, z, gap, z.astype(np.int8), 4.87)
    s = trace_series(tr, 0.6, 3.5)
    assert np.allclose(s["time_headway_s"][:, 1], 0.6)
    assert np.allclose(s["spacing_error_m"][:, 1], 0.0)
