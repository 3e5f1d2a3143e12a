"""In-lane target selection (paper eqs. 8-16) and what the agent does beyond the paper:
synthetic and held lines, the yaw-rate path, hysteresis at the lane edge, the baselines."""

from __future__ import annotations

import math

import pytest

from platoon.agent import perception as P  # noqa: N812
from platoon.agent.perception import LaneLine, LaneModel, RadarTrack


def track(x: float, y_left: float, slot: int) -> RadarTrack:
    """A track at (x, y) in the radar's axes (y to the left; the ESR's angle to the right)."""
    return RadarTrack(math.hypot(x, y_left), -math.degrees(math.atan2(y_left, x)), 0.0, 3, slot)


def line(c0: float, c1: float = 0.0, c2: float = 0.0, c3: float = 0.0, q: int = 3) -> LaneLine:
    return LaneLine(c0, c1, c2, c3, q, 60.0)


def test_eqs_8_to_16_by_hand() -> None:
    # A left curve of R = 250 m: boundaries y = +-1.75 + x^2 / 500 (C2 = 1 / (2R)).
    left, right = line(1.75, c2=1 / 500), line(-1.75, c2=1 / 500)
    dx = 1.9
    # At 30 m ahead the lane's centre is (30 + 1.9)^2 / 500 = 2.035 m to the left.
    inside = track(30.0, 2.0, 1)  # in the lane (straight ahead it would be out of the window)
    beside = track(25.0, -0.5, 2)  # x' = 26.9: RB = -1.75 + 1.447 = -0.303 > -0.5: outside
    far = track(60.0, 7.8, 3)  # x' = 61.9: centre 7.66 m left: in lane but farther
    got = P.select_target([beside, far, inside], left, right, dx, None)
    assert got is inside
    # By hand for `beside`: eq 8-9, 12, 15, 16.
    x, y = 25.0, -0.5
    rb = -1.75 + (x + dx) ** 2 / 500
    assert not rb < y
    # The naive window takes `beside` (|y| < 1.75, nearest); the yaw-rate path of the same
    # curvature (yaw rate = v / R) takes `inside`, as the camera does on a constant arc.
    assert P.select_in_lane_target([beside, far, inside], 1.75) is beside
    assert P.select_on_predicted_path([beside, far, inside], 25.0 / 250.0, 25.0, 1.75) is inside


def test_hysteresis_keeps_the_target_at_the_edge_but_not_beyond() -> None:
    left, right = line(1.75), line(-1.75)
    edge = track(20.0, 1.80, 5)  # 5 cm beyond the left boundary
    assert P.select_target([edge], left, right, 1.9, None) is None  # a newcomer: out
    assert P.select_target([edge], left, right, 1.9, 5) is edge  # the target: still in
    gone = track(20.0, 1.75 + P.HYSTERESIS_M + 0.01, 5)
    assert P.select_target([gone], left, right, 1.9, 5) is None
    # Where the lane is only held or predicted, the target stays longer.
    assert P.select_target([gone], left, right, 1.9, 5, unsure=True) is gone
    # A newcomer must be ENTER_M inside the boundary: just inside is not yet in.
    just = track(20.0, 1.75 - P.ENTER_M + 0.01, 6)
    assert P.select_target([just], left, right, 1.9, None) is None
    inside = track(20.0, 1.75 - P.ENTER_M - 0.01, 6)
    assert P.select_target([inside], left, right, 1.9, None) is inside


def test_fallbacks_one_line_both_lines_then_the_yaw_path() -> None:
    lanes = LaneModel(3.5)
    lanes.update(line(1.6, c2=0.002), line(0.0, q=0))  # the right line is worn
    left, right, travel, turn = lanes.boundaries(0.0, 20.0)
    assert lanes.source == P.LANES_SYNTHETIC
    assert right.y(10.0) == pytest.approx(1.6 - 3.5 + 0.002 * 100)
    # Both seen, then both gone: held for HOLD_S, moved by the travel and turn since.
    lanes.update(line(1.75, c2=0.002), line(-1.75, c2=0.002))
    lanes.update(line(0.0, q=0), line(0.0, q=1))
    for _ in range(50):  # 0.5 s at 20 m/s, turning at 0.08 rad/s
        lanes.motion(0.01, 20.0, 0.08)
    left, right, travel, turn = lanes.boundaries(0.08, 20.0)
    assert lanes.source == P.LANES_HELD
    assert travel == pytest.approx(10.0) and turn == pytest.approx(0.04)
    # A car 20 m ahead on the curve's path: x = 20, lane centre in the old axes at
    # x_old = 21.9 + 10: y_old = 0.002 * 31.9^2 = 2.035; now y = y_old - turn * x' = 1.159.
    on_path = track(20.0, 0.002 * 31.9**2 - 0.04 * 21.9, 1)
    assert P.select_target([on_path], left, right, 1.9, None, travel, turn) is on_path
    for _ in range(60):
        lanes.motion(0.01, 20.0, 0.08)
    left, right, _, _ = lanes.boundaries(0.08, 20.0)
    assert lanes.source == P.LANES_PATH
    # The yaw-rate path: curvature 0.08 / 20 = 0.004 1/m, y = 0.002 x^2 about the centre.
    assert left.y(10.0) == pytest.approx(1.75 + 0.2) and right.y(10.0) == pytest.approx(-1.55)


def test_without_lines_or_yaw_rate_the_window_is_straight() -> None:
    lanes = LaneModel(3.5)
    left, right, _, _ = lanes.boundaries(0.0, 25.0)
    t = [track(40.0, 1.6, 0), track(30.0, 1.8, 1)]
    assert P.select_target(t, left, right, 1.9, None) is t[0]
    assert P.select_in_lane_target(t, 1.75) is t[0]


def test_the_lateral_filter_follows_a_lane_change_and_halves_the_noise() -> None:
    import numpy as np

    f = P.LateralFilter(0.05)
    rng = np.random.default_rng(1)
    errs = []
    for k in range(200):
        y_true = 0.08 * k if k < 100 else 8.0  # 1.6 m/s across, then still
        tr = track(20.0, y_true + 0.15 * float(rng.standard_normal()), 2)
        tr.status = 1 if k == 0 else 3
        y = f.scan([tr])[2]
        if 20 <= k < 100 or k >= 140:
            errs.append(y - y_true)
    e = np.asarray(errs)
    assert abs(e.mean()) < 0.03  # no lag on the ramp
    assert e.std() < 0.6 * 0.15
    # A NEW status starts afresh where the scan says.
    assert f.scan([RadarTrack(20.0, 0.0, 0.0, 1, 2)])[2] == 0.0


def test_lines_that_are_no_lane_are_not_believed() -> None:
    lanes = LaneModel(3.5)
    lanes.update(line(1.7), line(-1.8))
    assert lanes.boundaries(0.0, 20.0)[2:] == (0.0, 0.0) and lanes.source == P.LANES_SEEN
    for left, right in (
        (line(1.0), line(-0.5)),  # 1.5 m wide
        (line(4.0), line(-2.5)),  # 6.5 m wide
        (line(-0.5), line(-6.0)),  # a left line right of the car, a right one 6 m off
    ):
        fresh = LaneModel(3.5)
        fresh.update(left, right)
        fresh.boundaries(0.0, 20.0)
        assert fresh.source == P.LANES_PATH, (left, right)
    # One good line of the two: the other is made from it.
    fresh = LaneModel(3.5)
    fresh.update(line(-0.5), line(-1.7))
    assert fresh.boundaries(0.0, 20.0)[0].c0 == pytest.approx(1.8)
    assert fresh.source == P.LANES_SYNTHETIC


def test_a_lying_yaw_rate_cannot_bend_the_path_off_the_car_ahead() -> None:
    assert P.path_curvature(0.1, 25.0) == pytest.approx(0.004)
    assert P.path_curvature(6.0, 25.0) == P.MAX_PATH_CURVATURE_PER_M  # 6 rad/s: a lie
    assert P.path_curvature(-6.0, 25.0) == -P.MAX_PATH_CURVATURE_PER_M
    assert P.path_curvature(float("nan"), 25.0) == 0.0
    ahead = track(17.0, 0.0, 1)
    lanes = LaneModel(3.5)
    left, right, travel, turn = lanes.boundaries(6.0, 25.0)
    assert P.select_target([ahead], left, right, 1.9, 1, travel, turn, unsure=True) is ahead
    assert P.select_on_predicted_path([ahead], 6.0, 25.0, 1.75) is ahead
