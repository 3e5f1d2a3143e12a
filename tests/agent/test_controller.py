"""Upper controller: the law against its closed forms, its limits, the standstill and low-speed
logic, and the feedforward's hand-over when its input comes and goes; the step's stages one by
one (at the end)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from platoon.agent.controller import (
    CACC,
    DCACC,
    AheadTerm,
    UpperController,
    UpperParams,
    accel_limit_mps2,
    approach_limit_mps2,
    creep_limit_mps2,
    emergency_decel_mps2,
    feedforward_input,
    inputs_finite,
    rate_limit_mps2,
    saturate_mps2,
)

DT = 0.01
# Limits lifted, so that the law itself is observed (the safety layers are tested apart).
UNLIMITED = dict(
    jerk_up_mps3=1e9,
    jerk_down_mps3=1e9,
    accel_max_low_mps2=1e3,
    accel_max_high_mps2=1e3,
    decel_max_mps2=1e3,
    set_speed_mps=1e3,
    approach_decel_mps2=1e6,
)


def on_policy_gap(p: UpperParams, v: float) -> float:
    return p.standstill_m + p.headway_s * v


@pytest.mark.parametrize(("e", "rr", "a"), [(0.1, 0.02, 0.1), (-0.4, 0.3, -0.5), (1.5, -0.2, 0.8)])
def test_pd_law_equals_its_closed_form(e: float, rr: float, a: float) -> None:
    """a_des = kP e + kD de/dt with kP = wK^2, kD = wK, de/dt = rr - h a (paper; eqs. 1-3),
    written out here by hand with the paper's numbers: wK = 2.5 rad/s, h = 0.6 s, s0 = 2 m."""
    p = UpperParams(controller="acc", headway_s=0.6, wk_radps=2.5, standstill_m=2.0, **UNLIMITED)
    ctl = UpperController(p, DT)
    v = 10.0
    gap = 2.0 + 0.6 * v + e
    expected = 6.25 * e + 2.5 * (rr - 0.6 * a)
    assert ctl.step(gap, rr, v, a, None) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("h", [0.6, 1.0])
def test_cacc_adds_f_of_s_of_the_predecessor_acceleration(h: float) -> None:
    """In equilibrium (e = 0, de/dt = 0), engaged, the output after a step of the predecessor's
    acceleration is the step response of F(s) = (tau s + 1)/(h s + 1) (scipy), sample by
    sample (the zero-order-hold discretisation is step invariant)."""
    p = UpperParams(controller="cacc", headway_s=h, **UNLIMITED)
    ctl = UpperController(p, DT)
    ctl.start_moving(10.0, 0.0)
    gap = on_policy_gap(p, 10.0)
    for _ in range(round(2 * p.ff_fade_s / DT)):  # engaged on a = 0, faded in to full weight
        assert ctl.step(gap, 0.0, 10.0, 0.0, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert ctl.ff_weight == 1.0
    out = np.array([ctl.step(gap, 0.0, 10.0, 0.0, 1.0) for _ in range(300)])
    t = np.arange(300) * DT
    _, ref = signal.step(signal.TransferFunction([p.tau_ff_s, 1.0], [h, 1.0]), T=t)
    assert np.max(np.abs(out - ref)) < 1e-9
    assert out[0] == pytest.approx(p.tau_ff_s / h)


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
    if ctl.emergency:  # the TTC layer brakes past the jerk limit, with what it computes
        assert gap is not None
        assert out == -emergency_decel_mps2(gap, rr, v, a_pred, p)
    else:
        assert prev - out <= p.jerk_down_mps3 * DT + 1e-12


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_input_never_pushes_and_never_comes_out(bad: float) -> None:
    """A sensor fault upstream: a braking command is held, a pushing one released (as fast as
    the braking jerk allows); the output is never NaN."""
    p = UpperParams()
    gap = on_policy_gap(p, 20.0)
    cases = [(bad, 0.0, 20.0, 0.0, 0.0), (gap, bad, 20.0, 0.0, 0.0), (gap, 0.0, 20.0, bad, 0.0),
             (gap, 0.0, bad, 0.0, 0.0), (gap, 0.0, 20.0, 0.0, bad)]  # fmt: skip
    for args in cases:
        ctl = UpperController(p, DT)
        ctl.start_moving(20.0, 0.0)
        for _ in range(100):
            pushing = ctl.step(gap + 1.0, 0.0, 20.0, 0.0, 0.0)
        assert pushing > 0.5
        outs = [ctl.step(*args) for _ in range(10)]
        assert all(np.isfinite(outs)) and outs[0] < pushing and outs[-1] == 0.0
        ctl = UpperController(p, DT)
        ctl.start_moving(20.0, 0.0)
        for _ in range(100):
            braking = ctl.step(gap - 3.0, 0.0, 20.0, 0.0, 0.0)
        assert braking < -0.5
        assert [ctl.step(*args) for _ in range(10)] == [braking] * 10


def test_iso_acceleration_envelope() -> None:
    p = UpperParams()
    assert accel_limit_mps2(0.0, p) == 4.0
    assert accel_limit_mps2(12.5, p) == pytest.approx(3.0)
    assert accel_limit_mps2(30.0, p) == 2.0


def test_standstill_hold_and_clean_start_behind_a_car_that_drives_off() -> None:
    p = UpperParams()
    ctl = UpperController(p, DT)
    # Stopped at the standstill distance behind a stopped car: hold.
    assert ctl.step(p.standstill_m, 0.0, 0.0, 0.0, 0.0) == 0.0
    assert ctl.holding
    # Closer than the standstill distance and the car ahead pulls away: held until the gap is
    # back to the standstill distance.
    ctl.step(p.standstill_m - 0.5, 3.0, 0.0, 0.0, 1.0)
    assert ctl.holding
    out = ctl.step(p.standstill_m + 0.5, 1.0, 0.0, 0.0, 1.0)
    assert not ctl.holding
    assert 0.0 < out <= p.jerk_up_mps3 * DT + 1e-12  # starts from zero, rate limited


@pytest.mark.parametrize("excess", [0.3, 1.4, 2.9])
def test_a_metre_or_two_behind_a_stopped_car_is_left_as_it_is(excess: float) -> None:
    """Today's code launched at up to 3 m/s^2 to close 1.4 m behind a stopped car (the braking
    scenario's figure): the car stays held, for as long as the car ahead stands."""
    p = UpperParams()
    ctl = UpperController(p, DT)
    gap = p.standstill_m + excess
    outs = [ctl.step(gap, 0.0, 0.0, 0.0, 0.0) for _ in range(500)]
    assert ctl.holding and max(outs) == 0.0


def test_arriving_slowly_behind_a_stopped_car_it_comes_to_rest_without_pushing() -> None:
    p = UpperParams()
    ctl = UpperController(p, DT)
    ctl.start_moving(0.8, 0.0)
    v = 0.8
    outs = []
    for _ in range(300):  # the car ahead stands: range rate = -v
        a = ctl.step(p.standstill_m + 1.3, -v, v, 0.0, 0.0)
        outs.append(a)
        v = 0.0 if ctl.holding else max(0.0, v + a * DT)  # the hold brake stops the car
    assert max(outs) <= 0.0 and v == 0.0 and ctl.holding


def test_a_queues_worth_of_room_is_closed_at_a_creep() -> None:
    """8 m behind a stopped car: it creeps up, at most 1 m/s^2 and 1.5 m/s, and stops at the
    standstill distance."""
    p = UpperParams()
    ctl = UpperController(p, DT)
    gap, v = p.standstill_m + 8.0, 0.0
    peak_a = peak_v = 0.0
    for _ in range(3000):
        a = ctl.step(gap, -v, v, 0.0, 0.0)
        peak_a, peak_v = max(peak_a, a), max(peak_v, v)
        v = 0.0 if ctl.holding else max(0.0, v + a * DT)  # the hold brake stops the car
        gap -= v * DT
    assert peak_a <= p.creep_accel_mps2 + 1e-12
    assert peak_v <= p.creep_speed_mps + 1e-3
    assert v == 0.0 and p.standstill_m <= gap <= p.standstill_m + p.creep_excess_m


def test_it_launches_normally_once_the_car_ahead_moves() -> None:
    """Behind a car that drives off (radar: its speed 2 m/s), the low-speed envelope is off: the
    start is the ordinary law's, rate limited, beyond the creep's 1 m/s^2."""
    p = UpperParams()
    ctl = UpperController(p, DT)
    ctl.step(p.standstill_m + 1.4, 0.0, 0.0, 0.0, 0.0)
    assert ctl.holding
    outs = [ctl.step(p.standstill_m + 1.4, 2.0, 0.0, 0.0, None) for _ in range(100)]
    assert not ctl.holding and max(outs) > p.creep_accel_mps2


def engaged_pair(p_cacc: UpperParams, v: float) -> tuple[UpperController, UpperController]:
    cacc = UpperController(p_cacc, DT)
    acc = UpperController(UpperParams(controller="acc", headway_s=p_cacc.headway_s), DT)
    for c in (cacc, acc):
        c.start_moving(v, 0.0)
    return cacc, acc


def test_the_car_never_accelerates_on_an_acceleration_it_no_longer_hears() -> None:
    """The predecessor's BSMs said +2 m/s^2 (engaged, faded in); then they stop (stale). From
    the first step without them the feedforward adds nothing: the CACC's output falls to the
    ACC law's as fast as the braking jerk allows and never rises above it. Today's code kept
    filtering the held +2 m/s^2 while its weight faded over 1 s (about 1.5 s of push)."""
    p = UpperParams(controller="cacc", headway_s=0.6)
    cacc, acc = engaged_pair(p, 20.0)
    gap = on_policy_gap(p, 20.0)
    for _ in range(300):
        cacc.step(gap, 0.0, 20.0, 0.0, 2.0)
        acc.step(gap, 0.0, 20.0, 0.0, None)
    assert cacc.a_des_mps2 > 1.5
    gone = [(cacc.step(gap, 0.0, 20.0, 0.0, None), acc.step(gap, 0.0, 20.0, 0.0, None))
            for _ in range(200)]  # fmt: skip
    excess = np.array([c - a for c, a in gone])
    assert np.all(np.diff(excess) <= 1e-12)  # only ever coming down
    settle = int(np.ceil(2.0 / (p.jerk_down_mps3 * DT))) + 1
    assert np.all(np.abs(excess[settle:]) < 1e-12)
    assert cacc.ff_mps2 == 0.0 and cacc.mode == "acc"


def test_a_braking_feedforward_decays_when_its_input_goes() -> None:
    """A feedforward that was braking (-3 m/s^2) is not dropped at once: it decays with
    ff_decay_s (the car does not let go of a brake it was told about all at once)."""
    p = UpperParams(controller="cacc", headway_s=0.6)
    cacc, _ = engaged_pair(p, 20.0)
    gap = on_policy_gap(p, 20.0)
    for _ in range(300):
        cacc.step(gap, 0.0, 20.0, 0.0, -3.0)
    before = cacc.ff_mps2
    cacc.step(gap, 0.0, 20.0, 0.0, None)
    tail = [cacc.ff_mps2]
    for _ in range(99):
        cacc.step(gap, 0.0, 20.0, 0.0, None)
        tail.append(cacc.ff_mps2)
    assert before < -2.9
    k = np.exp(-DT / p.ff_decay_s)
    assert tail == pytest.approx([before * k ** (i + 1) for i in range(100)], rel=1e-9)


def test_the_feedforward_fades_in_when_its_input_returns() -> None:
    """Re-engaged on a constant +1 m/s^2: the filter starts in its steady state (no step
    response replayed) and the weight rises linearly over ff_fade_s."""
    p = UpperParams(controller="cacc", headway_s=0.6, ff_fade_s=1.0)
    cacc, _ = engaged_pair(p, 20.0)
    gap = on_policy_gap(p, 20.0)
    cacc.step(gap, 0.0, 20.0, 0.0, None)
    ff = []
    for _ in range(150):
        cacc.step(gap, 0.0, 20.0, 0.0, 1.0)
        ff.append(cacc.ff_mps2)
    ramp = [min(1.0, (i + 1) * DT / 1.0) for i in range(150)]
    assert ff == pytest.approx(ramp, abs=1e-9)
    assert cacc.mode == "cacc"


def test_a_formed_start_takes_the_first_input_at_full_weight() -> None:
    p = UpperParams(controller="cacc", headway_s=0.6)
    ctl = UpperController(p, DT)
    ctl.start_moving(20.0, 0.0, formed=True)
    gap = on_policy_gap(p, 20.0)
    ctl.step(gap, 0.0, 20.0, 0.0, None)  # no BSM yet: ACC
    assert ctl.mode == "acc"
    ctl.step(gap, 0.0, 20.0, 0.0, 0.5)
    assert ctl.mode == "cacc" and ctl.ff_weight == 1.0 and ctl.ff_mps2 == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("v0", "gap0"), [(0.0, 40.0), (3.1, 40.0), (3.1, 200.0), (10.0, 100.0), (20.0, 200.0)]
)
@pytest.mark.parametrize("controller", ["acc", "cacc"])
def test_a_car_standing_far_ahead_is_approached_and_stopped_behind(
    controller: str, v0: float, gap0: float
) -> None:
    """The simulator's car (plant, low-level loop) towards a car standing gap0 ahead. The linear
    law alone accelerated at 4 m/s^2 on the large spacing error and braked too late: from
    3.1 m/s it hit a car 40 m ahead at 3.8 m/s, one 200 m ahead at 22 m/s."""
    from platoon.agent.longitudinal import ControlParams, LongitudinalController
    from platoon.sim.car.plant import Plant
    from platoon.vehicle import FUSION

    up = UpperParams(controller=controller)
    lc = LongitudinalController(ControlParams(upper=up))
    lc.upper.start_moving(v0, 0.0)
    car = Plant(FUSION, 0.0, v0)
    a_pred = 0.0 if controller == "cacc" else None
    for _ in range(9000):
        gap = gap0 - car.x_m
        assert gap > up.standstill_m - 0.5, f"within {gap:.2f} m at {car.v_mps:.1f} m/s"
        thr, brk = lc.step(car.v_mps, car.accel_mps2, gap, -car.v_mps, a_pred)
        car.step(thr, brk, DT)
    assert car.v_mps == 0.0 and gap0 - car.x_m <= up.standstill_m + up.creep_excess_m + 0.5


def test_a_brake_it_was_told_about_is_not_dropped_when_the_input_returns() -> None:
    """The predecessor brakes at -6 m/s^2; its BSMs go missing for a moment (stale, or one that
    failed the radar check), then come back still saying -6: the feedforward keeps braking
    (the tail decays; the re-engaged input fades in), instead of falling to about 0."""
    p = UpperParams(controller="cacc", headway_s=0.6)
    cacc, _ = engaged_pair(p, 20.0)
    gap = on_policy_gap(p, 20.0)
    for _ in range(300):
        cacc.step(gap, 0.0, 20.0, 0.0, -6.0)
    ff = []
    for k in range(60):
        cacc.step(gap, 0.0, 20.0, 0.0, None if k < 8 else -6.0)
        ff.append(cacc.ff_mps2)
    k = np.exp(-DT / p.ff_decay_s)
    assert ff[8] <= ff[7] * k + 1e-9  # the brake goes on decaying, not to the fade's 0.06
    assert max(ff) <= -6.0 * k**60 + 1e-9


# -- the held headway and the TTC layer (issue 13) --------------------------------------------
def test_the_headway_widens_to_the_floor_at_its_rate_and_narrows_after_a_wait() -> None:
    """A floor above the user's 0.3 s: the held headway rises so that the desired gap opens at
    widen_rate_mps (1 m/s at 25 m/s: 0.04 s of headway per s) and stops at the floor; a
    floor that falls again is followed only after narrow_after_s, at the same rate."""
    p = UpperParams(headway_s=0.3)
    ctl = UpperController(p, DT)
    v = 25.0
    ctl.start_moving(v, 0.0)
    ctl.set_floor(0.35)
    held = []
    for _ in range(300):
        ctl.step(on_policy_gap(p, v), 0.0, v, 0.0, 0.0)
        held.append(ctl.headway_s)
    rate = p.widen_rate_mps / v
    assert held[0] == pytest.approx(0.3 + rate * DT)
    assert held[99] == pytest.approx(0.3 + rate * 100 * DT)
    assert held[-1] == 0.35  # (0.05 s at 0.04 s/s: reached after 1.25 s)
    ctl.set_floor(0.0)  # the link is back: the user's headway again, after a wait
    for _ in range(round(p.narrow_after_s / DT) - 1):
        ctl.step(on_policy_gap(p, v), 0.0, v, 0.0, 0.0)
    assert ctl.headway_s == 0.35
    ctl.step(on_policy_gap(p, v), 0.0, v, 0.0, 0.0)
    assert ctl.headway_s == pytest.approx(0.35 - rate * DT)


def test_widening_enters_the_spacing_error_not_its_rate() -> None:
    """The first step of a widening, at the old headway's policy gap, cruising: the law asks
    kP (gap - s0 - h_new v), the derivative term nothing (it sees the true relative speed)."""
    p = UpperParams(controller="acc", headway_s=0.3, **UNLIMITED)
    ctl = UpperController(p, DT)
    v = 25.0
    ctl.start_moving(v, 0.0)
    ctl.set_floor(0.6)
    gap = on_policy_gap(p, v)
    out = ctl.step(gap, 0.0, v, 0.0, None)
    h_new = 0.3 + p.widen_rate_mps / v * DT
    assert ctl.headway_s == pytest.approx(h_new)
    assert out == pytest.approx(p.wk_radps**2 * (gap - p.standstill_m - h_new * v))


@pytest.mark.parametrize(
    ("gap", "rr", "v", "a_t", "need"),
    [
        # the closing ends at the margin, the target still moving: b_t + c^2 / (2 room)
        (10.0, -11.0, 25.0, 0.0, 121.0 / (2 * 9.5)),
        (10.0, -11.0, 25.0, -1.0, 1.0 + 121.0 / (2 * 9.5)),  # (it moves 14 s more)
        # the target stops first (in 0.25 s; the closing would end in 2 * 7 / 8 s): stop
        # behind where it stops, v^2 / (2 (room + v_t^2 / (2 b_t)))
        (7.5, -8.0, 10.0, -8.0, 100.0 / (2 * (7.0 + 4.0 / 16.0))),
        # it stands: v^2 / (2 room)
        (5.0, -5.0, 5.0, 0.0, 25.0 / 9.0),
        # no room left: the vehicle's capacity
        (0.4, -1.0, 5.0, 0.0, 9.0),
    ],
)
def test_emergency_deceleration_closed_forms(
    gap: float, rr: float, v: float, a_t: float, need: float
) -> None:
    p = UpperParams()
    assert emergency_decel_mps2(gap, rr, v, a_t, p) == pytest.approx(min(need, p.decel_max_mps2))


def test_the_ttc_layer_acts_only_below_its_ttc_and_only_when_closing() -> None:
    p = UpperParams()
    assert emergency_decel_mps2(10.0, 2.0, 25.0, -9.0, p) is None  # opening
    assert emergency_decel_mps2(10.0, -9.0, 25.0, 0.0, p) is None  # TTC 1.1 s
    assert emergency_decel_mps2(10.0, -11.0, 25.0, 0.0, p) is not None  # TTC 0.91 s


def test_the_ttc_layer_brakes_past_the_comfort_limits_when_the_law_brakes_too_little() -> None:
    """Cruising at 25 m/s, a car appears 8 m ahead closing at 10 m/s (TTC 0.8 s): the first
    command is the layer's deceleration (10^2 / (2 * 7.5) = 6.7 m/s^2) at once, not the jerk
    limiter's 0.3 m/s^2 per step; without such a car the layer never acts."""
    p = UpperParams()
    ctl = UpperController(p, DT)
    ctl.start_moving(25.0, 0.0)
    ctl.step(None, 0.0, 25.0, 0.0, None)
    assert not ctl.emergency
    out = ctl.step(8.0, -10.0, 25.0, 0.0, None)
    assert ctl.emergency
    assert out == pytest.approx(-100.0 / 15.0)


# -- the step's stages, one by one ---------------------------------------------------------------


def test_the_approach_envelope_is_zero_at_the_speed_that_stops_in_the_room() -> None:
    """k_a (sqrt(v_t^2 + 2 b room) - v): 0 at v = sqrt(v_t^2 + 2 b room), the speed from which
    braking at b stops the car s0 behind a target at v_t (b = 3 m/s^2, k_a = 2 /s); the target's
    speed and the room are floored at 0 (a car inside the standstill distance, a target backing
    up: the envelope asks to stop)."""
    p = UpperParams()
    v_stop = (4.0**2 + 2.0 * 3.0 * 10.0) ** 0.5
    assert approach_limit_mps2(4.0, 10.0, v_stop, p) == pytest.approx(0.0, abs=1e-12)
    assert approach_limit_mps2(4.0, 10.0, 0.0, p) == pytest.approx(2.0 * v_stop)
    assert approach_limit_mps2(-1.0, -0.5, 3.0, p) == -6.0


def test_the_creep_limit_comes_to_rest_or_creeps_up() -> None:
    """With no room to leave (``leave_it``): -v / creep_stop_s (1 s); with a queue's worth:
    k_c (creep_speed - v) (2 /s, 1.5 m/s) at most creep_accel (1 m/s^2)."""
    p = UpperParams()
    assert creep_limit_mps2(0.5, True, p) == -0.5
    assert creep_limit_mps2(0.5, False, p) == 1.0  # 2.0 asked, the creep's acceleration kept
    assert creep_limit_mps2(1.2, False, p) == pytest.approx(0.6)
    assert creep_limit_mps2(2.0, False, p) == pytest.approx(-1.0)  # above the creep speed


@settings(max_examples=300, deadline=None)
@given(
    a=st.floats(-50.0, 50.0),
    prev=st.floats(-10.0, 5.0),
    v=st.floats(0.0, 45.0),
)
def test_saturation_and_rate_limit_clamp_and_leave_what_is_inside(a, prev, v) -> None:
    p = UpperParams()
    up, down = p.jerk_up_mps3 * DT, p.jerk_down_mps3 * DT
    sat = saturate_mps2(a, v, p)
    assert sat == min(max(a, -p.decel_max_mps2), accel_limit_mps2(v, p))
    lim = rate_limit_mps2(a, prev, up, down)
    assert lim == min(max(a, prev - down), prev + up)


def test_the_feedforward_input_blends_the_far_terms_and_falls_back_on_the_estimate() -> None:
    """(1 - w_a) a_pred + w_a a_far with the BSM; without one, dCACC's on-board estimate, and in
    plain CACC nothing (the loop runs as ACC)."""
    far = (0.0, 0.0, -1.0, 0.25, 0.0, 0.0)  # a_far = -1 m/s^2 at w_a = 0.25
    assert feedforward_input(1.0, far, -2.0, True) == (0.5, CACC)
    assert feedforward_input(1.0, None, -2.0, True) == (1.0, CACC)  # the BSM first
    assert feedforward_input(None, None, -2.0, True) == (-2.0, DCACC)
    assert feedforward_input(None, None, -2.0, False) == (None, CACC)
    assert feedforward_input(None, None, None, True) == (None, CACC)


@pytest.mark.parametrize("which", range(7))
def test_one_non_finite_input_of_any_kind_fails_the_guard(which: int) -> None:
    """Each of the step's inputs alone, also a far vehicle's; an absent one (None) is no fault."""
    assert inputs_finite(None, 0.0, 10.0, 0.0, None, None, ())
    args: list = [20.0, 0.0, 10.0, 0.0, 0.5, 0.2, (AheadTerm(9, 2, 40.0, 10.0, 0.0),)]
    assert inputs_finite(*args)
    args[which] = (AheadTerm(9, 2, 40.0, float("nan"), 0.0),) if which == 6 else float("inf")
    assert not inputs_finite(*args)
