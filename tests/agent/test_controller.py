"""Upper controller: the law, its limits, the standstill logic and the mode fade."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon.agent.controller import (
    UpperController,
    UpperParams,
    accel_limit_mps2,
    pd_accel_mps2,
)

DT = 0.01


def test_pd_law_is_kp_e_plus_kd_edot() -> None:
    p = UpperParams(controller="acc", headway_s=0.6, wk_radps=2.5)
    ctl = UpperController(p, DT)
    ctl.a_des_mps2 = 0.5  # pretend we were already there (no rate limit in the way)
    gap, v, rr, a = 2.0 + 0.6 * 10.0 + 0.1, 10.0, 0.02, 0.1
    e, edot = 0.1, 0.02 - 0.6 * 0.1
    expected = 2.5**2 * e + 2.5 * edot
    assert pd_accel_mps2(e, edot, 2.5) == pytest.approx(expected)
    ctl.a_des_mps2 = expected
    assert ctl.step(gap, rr, v, a, None) == pytest.approx(expected)


def test_cacc_adds_the_filtered_predecessor_acceleration() -> None:
    p = UpperParams(controller="cacc", headway_s=0.6)
    ctl = UpperController(p, DT)
    ctl.start_moving(10.0, 0.0)
    # In equilibrium (e = 0, de/dt = 0) the output is F(s) of the predecessor's acceleration:
    # its first sample after a step of 1 m/s^2 is tau/h (then the rate limit, 5 m/s^3 x dt).
    out = ctl.step(2.0 + 0.6 * 10.0, 0.0, 10.0, 0.0, 1.0)
    assert out == pytest.approx(min(p.tau_ff_s / p.headway_s, p.jerk_up_mps3 * DT))


@settings(max_examples=300, deadline=None)
@given(
    gap=st.one_of(st.none(), st.floats(0.0, 200.0)),
    rr=st.floats(-30.0, 30.0),
    v=st.floats(0.0, 45.0),
    a=st.floats(-10.0, 5.0),
    a_pred=st.one_of(st.none(), st.floats(-10.0, 5.0)),
    prev=st.floats(-9.0, 4.0),
)
def test_output_respects_saturation_and_rate_limits(gap, rr, v, a, a_pred, prev) -> None:
    p = UpperParams()
    ctl = UpperController(p, DT)
    ctl.a_des_mps2 = prev
    out = ctl.step(gap, rr, v, a, a_pred)
    if ctl.holding:
        assert out == 0.0
        return
    assert -p.decel_max_mps2 - 1e-12 <= out <= max(prev, accel_limit_mps2(v, p)) + 1e-12
    assert out - prev <= p.jerk_up_mps3 * DT + 1e-12
    assert prev - out <= p.jerk_down_mps3 * DT + 1e-12


def test_iso_acceleration_envelope() -> None:
    p = UpperParams()
    assert accel_limit_mps2(0.0, p) == 4.0
    assert accel_limit_mps2(12.5, p) == pytest.approx(3.0)
    assert accel_limit_mps2(30.0, p) == 2.0


def test_standstill_hold_and_clean_start() -> None:
    p = UpperParams()
    ctl = UpperController(p, DT)
    # Stopped at the standstill distance behind a stopped car: hold.
    assert ctl.step(p.standstill_m, 0.0, 0.0, 0.0, 0.0) == 0.0
    assert ctl.holding
    # A little farther than the standstill distance: still hold (no creeping up).
    ctl.step(p.standstill_m + 0.03, 0.0, 0.0, 0.0, 0.0)
    assert ctl.holding
    # Closer than the standstill distance and the car ahead pulls away hard: stays held
    # until the gap is back to the standstill distance.
    ctl.step(p.standstill_m - 0.5, 3.0, 0.0, 0.0, 1.0)
    assert ctl.holding
    out = ctl.step(p.standstill_m + 0.5, 1.0, 0.0, 0.0, 1.0)
    assert not ctl.holding
    assert 0.0 < out <= p.jerk_up_mps3 * DT + 1e-12  # starts from zero, rate limited


def test_mode_fades_between_cacc_and_acc() -> None:
    p = UpperParams(controller="cacc", ff_fade_s=1.0)
    ctl = UpperController(p, DT)
    ctl.start_moving(20.0, 0.0)
    gap = 2.0 + 0.6 * 20.0
    for _ in range(50):
        ctl.step(gap, 0.0, 20.0, 0.0, 1.0)
    assert ctl.mode == "cacc" and ctl.ff_weight == 1.0
    ctl.step(gap, 0.0, 20.0, 0.0, None)
    assert ctl.mode == "acc"
    assert ctl.ff_weight == pytest.approx(1.0 - DT / 1.0)
    for _ in range(200):
        ctl.step(gap, 0.0, 20.0, 0.0, None)
    assert ctl.ff_weight == 0.0
