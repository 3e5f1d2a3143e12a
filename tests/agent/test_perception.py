"""The in-lane choice and the target tracker (IMM Kalman filter) against noisy radar scans."""

import math

import numpy as np
import pytest

from platoon.agent.can_io import TRACK_NONE, TRACK_UPDATED
from platoon.agent.perception import RadarTrack, TargetTracker, select_in_lane_target

DT = 0.01
SIG_R, SIG_RR = 0.125, 0.06  # the ESR's mid-range beam (facts.md), as SensorParams reads it


def tracker(raw: bool = False) -> TargetTracker:
    return TargetTracker(DT, SIG_R, SIG_RR, 0.02, 1.5, 0.03, raw=raw)


def follow(target_accel, seconds: float, seed: int = 2, v2v_sigma: float | None = None):
    """The own car cruises at 20 m/s; the target starts 20 m ahead at 20 m/s and accelerates
    as ``target_accel(t)`` says. Radar scans every 50 ms with the sensor model's noise."""
    rng = np.random.default_rng(seed)
    tr = tracker()
    gap, rr = 20.0, 0.0
    rows = []
    for k in range(round(seconds / DT)):
        t = k * DT
        a_t = target_accel(t)
        tr.predict(0.0, DT)
        if k % 5 == 0:
            tr.update(gap + SIG_R * rng.standard_normal(), rr + SIG_RR * rng.standard_normal(), 0.0)
        if v2v_sigma is not None and k % 10 == 0:
            tr.update_range_rate(rr + v2v_sigma * rng.standard_normal(), v2v_sigma)
        g, r = tr.extrapolated()
        rows.append((t, g - gap, r - rr, tr.manoeuvre_probability))
        gap += rr * DT + 0.5 * a_t * DT * DT
        rr += a_t * DT
    return np.array(rows)


def test_in_lane_choice_is_the_nearest_track_inside_half_a_lane() -> None:
    tracks = [
        RadarTrack(30.0, 0.0, 0.0, TRACK_UPDATED),
        RadarTrack(20.0, math.degrees(math.atan2(2.5, 20.0)), 0.0, TRACK_UPDATED),  # next lane
        RadarTrack(10.0, 0.0, 0.0, TRACK_NONE),  # an empty slot
    ]
    assert select_in_lane_target(tracks, 1.75) is tracks[0]


def test_cruising_the_estimate_is_several_times_better_than_a_scan() -> None:
    rows = follow(lambda t: 0.0, 30.0)[1000:]
    assert np.std(rows[:, 2]) < 0.25 * SIG_RR
    assert np.std(rows[:, 1]) < 0.5 * SIG_R
    assert np.max(rows[:, 3]) < 0.5  # never took the cruise for a manoeuvre


def test_a_braking_target_is_followed_within_a_few_scans() -> None:
    """The target brakes at 6 m/s^2 from t = 10 s: the manoeuvre model takes over within 0.3 s,
    and the range error never reaches 0.5 m (a single cruise model would lag by metres)."""
    rows = follow(lambda t: -6.0 if 10.0 <= t < 12.0 else 0.0, 14.0)
    after = rows[(rows[:, 0] >= 10.0)]
    took_over = after[after[:, 3] > 0.5][0, 0]
    assert took_over - 10.0 <= 0.3
    assert np.max(np.abs(after[:, 1])) < 0.5
    settled = rows[(rows[:, 0] >= 10.5) & (rows[:, 0] < 12.0)]
    assert np.max(np.abs(settled[:, 2])) < 0.3


def test_the_v2v_relative_speed_sharpens_the_range_rate() -> None:
    alone = follow(lambda t: 0.0, 30.0)[1000:, 2]
    fused = follow(lambda t: 0.0, 30.0, v2v_sigma=0.008)[1000:, 2]
    assert np.std(fused) < 0.5 * np.std(alone)


def test_another_object_restarts_the_track_at_its_range() -> None:
    tr = tracker()
    tr.update(30.0, 0.0, 0.0)
    for _ in range(5):
        tr.predict(0.0, DT)
    tr.update(18.0, -1.0, 0.0)  # a car cut in 12 m closer
    assert tr.extrapolated() == pytest.approx((18.0, -1.0))


def test_raw_extrapolates_the_newest_scan_with_its_range_rate() -> None:
    tr = tracker(raw=True)
    tr.update(20.0, -2.0, 0.0)
    for _ in range(3):
        tr.predict(0.0, DT)
    assert tr.extrapolated() == pytest.approx((20.0 - 2.0 * 3 * DT, -2.0))


def standstill_gap_errors(seconds: float, v2v: bool, trials: int = 200) -> tuple[float, float]:
    """Both cars stand 2 m apart, the radar scans every 50 ms and (``v2v``) the predecessor's
    BSM says every 100 ms that the relative speed is 0. The spread over ``trials`` runs of
    the tracker's gap error after ``seconds``, and of the mean of the same scans' ranges."""
    rng = np.random.default_rng(7)
    trk, avg = [], []
    for _ in range(trials):
        tr = tracker()
        ranges = []
        for k in range(round(seconds / DT)):
            tr.predict(0.0, DT)
            if k % 5 == 0:
                ranges.append(2.0 + SIG_R * rng.standard_normal())
                tr.update(ranges[-1], SIG_RR * rng.standard_normal(), 0.0)
            if v2v and k % 10 == 3:
                tr.update_range_rate(0.0, 0.013)  # (core's sigma for a 0.2 s old BSM)
        trk.append(tr.extrapolated()[0] - 2.0)
        avg.append(float(np.mean(ranges)) - 2.0)
    return float(np.std(trk)), float(np.std(avg))


def test_at_a_standstill_the_v2v_speed_makes_the_gap_the_mean_of_every_scan() -> None:
    """Standing behind a standing car, the best estimate of a constant gap from white range
    noise is the mean of every scan so far, sigma / sqrt(N) (N = 60 scans in 3 s: 0.016 m).
    With the V2V relative speed (exactly 0: the cruise model's rate pinned) the tracker is that
    mean; on the radar's range rate alone it forgets old scans and is some 40 % worse. (This
    error, 2-4 cm when the cars of benchmarks/vs_sumo.py's trace start one after another, is
    what their noisy L2 ratio's excess over the noise-free one comes from.)"""
    trk, avg = standstill_gap_errors(3.0, v2v=True)
    assert avg == pytest.approx(SIG_R / math.sqrt(60), rel=0.15)  # (200 trials: 5 % per sigma)
    assert trk < 1.05 * avg
    trk_radar, avg_radar = standstill_gap_errors(3.0, v2v=False)
    assert trk_radar > 1.2 * avg_radar
