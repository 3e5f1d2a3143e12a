"""The simulated sensors: noise with the documented statistics, deterministic, order-free."""

import numpy as np
import pytest
from scipy import stats

from platoon.sim.car.sensors import CarSensors, SensorParams

P = SensorParams()
N = 20_000


def test_noise_has_the_documented_statistics() -> None:
    cs = CarSensors(P, seed=4, vehicle=3, noisy=True)
    speed = np.array([cs.speed_mps(k, 20.0) for k in range(N)]) - 20.0
    accel = np.array([cs.accel_mps2(k, 0.0) for k in range(N)])
    assert speed.std() == pytest.approx(P.wheel_speed_sigma_rel * 20.0, rel=0.05)
    assert accel.std() == pytest.approx(P.accel_noise_sigma_mps2, rel=0.05)
    assert accel.mean() == pytest.approx(cs.accel_bias_mps2, abs=4 * 0.03 / np.sqrt(N))
    for gap, sigma_r in ((30.0, P.radar_range_sigma_mid_m), (100.0, P.radar_range_sigma_long_m)):
        tracks = [cs.radar(k, gap, 0.5) for k in range(N)]
        r = np.array([t.range_m for t in tracks if t is not None]) - gap
        rr = np.array([t.range_rate_mps for t in tracks if t is not None]) - 0.5
        assert r.std() == pytest.approx(sigma_r, rel=0.05)
        assert rr.std() == pytest.approx(P.radar_range_rate_sigma_mps, rel=0.05)


def test_biases_differ_by_car_and_seed_and_repeat_exactly() -> None:
    """One accelerometer bias per (seed, car), N(0, sigma_b^2) with sigma_b =
    ``accel_bias_sigma_mps2`` (0.05 m/s^2, facts.md), checked on 100 seeds x 20 cars
    (n = 2000 draws, about 0.3 s): the sample variance two-sided against its chi-square
    interval, (n - 1) s^2 / sigma_b^2 ~ chi2(n - 1), the mean against N(0, sigma_b^2 / n), and
    the shape by Kolmogorov-Smirnov against N(0, sigma_b^2), each at alpha = 1e-6. The streams
    are deterministic, so the test passes or fails for good; correct draws fail it for these
    seeds with probability at most 3e-6 (the three checks' sum). The bounds are s / sigma_b
    within [0.923, 1.078] and |mean| below 0.0055 m/s^2: biases scaled by 0.9 or 1.08, offset
    by 0.007 m/s^2, or uniform with the right variance fail."""
    alpha = 1e-6
    sigma_b = P.accel_bias_sigma_mps2
    assert sigma_b == 0.05
    biases = {
        (s, v): CarSensors(P, s, v, True).accel_bias_mps2 for s in range(100) for v in range(20)
    }
    b = np.array(list(biases.values()))
    n = b.size
    assert len(set(b.tolist())) == n  # every car and seed its own
    chi2 = (n - 1) * np.var(b, ddof=1) / sigma_b**2
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n - 1)
    assert lo < chi2 < hi, (lo, chi2, hi)
    assert abs(b.mean()) < stats.norm.isf(alpha / 2) * sigma_b / np.sqrt(n)
    assert stats.kstest(b, stats.norm(0.0, sigma_b).cdf).pvalue > alpha
    assert CarSensors(P, 1, 2, True).accel_bias_mps2 == biases[(1, 2)]
    assert CarSensors(P, 1, 2, False).accel_bias_mps2 == 0.0


def test_readings_do_not_depend_on_the_order_they_are_read_in() -> None:
    """Both backends read the same numbers whatever order their loops take."""
    a, b = CarSensors(P, 7, 1, True), CarSensors(P, 7, 1, True)
    ks = list(range(3000))
    forward = [a.speed_mps(k, 15.0) for k in ks]
    rng = np.random.default_rng(0)
    shuffled = rng.permutation(ks)
    readings = [b.speed_mps(int(k), 15.0) for k in shuffled]
    backward = dict(zip(shuffled.tolist(), readings, strict=True))
    assert forward == [backward[k] for k in ks]


def test_the_wheel_speed_is_coarse_below_1_mps_and_zero_at_a_crawl() -> None:
    cs = CarSensors(P, 0, 1, True)
    low = {round(cs.speed_mps(k, 0.5), 9) for k in range(2000)}
    assert low <= {0.4, 0.5, 0.6}
    assert {cs.speed_mps(k, 0.01) for k in range(2000)} == {0.0}
    assert min(cs.speed_mps(k, 0.0) for k in range(2000)) == 0.0  # never negative


def test_noise_free_sensors_report_the_truth() -> None:
    cs = CarSensors(P, 0, 1, noisy=False)
    assert (cs.speed_mps(5, 12.3), cs.accel_mps2(5, -0.4), cs.position_m(5, 99.0)) == (
        12.3, -0.4, 99.0,
    )  # fmt: skip
    track = cs.radar(5, 25.0, -0.3)
    assert track is not None and (track.range_m, track.angle_deg, track.range_rate_mps) == (
        25.0, 0.0, -0.3,
    )  # fmt: skip
    assert cs.radar(5, 250.0, 0.0) is None  # beyond the track frame's 204.7 m


def test_gnss_errors_are_mostly_common_to_the_platoons_cars() -> None:
    """Satellite and atmosphere errors are shared by nearby receivers: across 200 runs the
    offset of car 3 against car 2 has the per-car spread (0.3 m x sqrt 2), however large the
    offset each car has alone (1.5 m in common)."""
    pairs = []
    for seed in range(200):
        a, b = CarSensors(P, seed, 2, True), CarSensors(P, seed, 3, True)
        pairs.append((a.position_m(0, 0.0), b.position_m(0, 0.0)))
    x = np.array(pairs)
    assert np.std(x[:, 0]) == pytest.approx(np.hypot(1.5, 0.3), rel=0.2)
    assert np.std(x[:, 1] - x[:, 0]) == pytest.approx(0.3 * np.sqrt(2), rel=0.2)


@pytest.mark.parametrize("noisy", [True, False])
def test_read_gives_each_sensors_own_numbers(noisy: bool) -> None:
    """``read`` (the world's one call per car and step) is the three sensors' readings, bit for
    bit, across block boundaries, below the coarse speed, and on a grade."""
    a, b = CarSensors(P, 3, 2, noisy), CarSensors(P, 3, 2, noisy)
    rng = np.random.default_rng(1)
    for k in [*range(0, 3000, 7), 1023, 1024, 2047, 5000, 17]:
        v, acc, x = rng.uniform(0.0, 40.0), rng.normal(0.0, 1.0), rng.uniform(-100.0, 1e4)
        grade = 0.0 if k % 2 else rng.normal(0.0, 0.05)
        if k % 5 == 0:
            v = rng.uniform(0.0, 1.2)  # the coarse wheel speed
        got = a.read(k, v, acc, grade, x)
        assert got == (b.speed_mps(k, v), b.accel_mps2(k, acc, grade), b.position_m(k, x))
