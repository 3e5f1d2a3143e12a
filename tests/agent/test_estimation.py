"""The own car's speed and acceleration from the wheel speed and the accelerometer together."""

import numpy as np
import pytest

from platoon.agent.estimation import EgoMotion, SensingParams

DT = 0.01


def drive(bias: float, seconds: float, accel: float = 0.0, v0: float = 20.0, seed: int = 1):
    """A car at v0 accelerating at ``accel``; noisy, biased accelerometer (0.03 m/s^2 white),
    jittery wheel speed (0.02 m/s, the sensor model's at 20 m/s)."""
    rng = np.random.default_rng(seed)
    ego = EgoMotion(SensingParams(), DT)
    ego.start(v0, 0.0)
    n = round(seconds / DT)
    v = v0 + accel * DT * np.arange(1, n + 1)
    out = np.empty((n, 3))
    for k in range(n):
        ego.step(v[k] + 0.02 * rng.standard_normal(), accel + bias + 0.03 * rng.standard_normal())
        out[k] = ego.v_mps, ego.a_mps2, ego.bias_mps2
    return v, out


@pytest.mark.parametrize("bias", [-0.08, 0.0, 0.05])
def test_the_accelerometer_bias_is_learnt_from_the_wheel_speed(bias: float) -> None:
    _, out = drive(bias, 40.0)
    assert np.mean(out[-1000:, 2]) == pytest.approx(bias, abs=0.01)
    assert np.mean(out[-1000:, 1]) == pytest.approx(0.0, abs=0.01)  # bias-corrected


def test_the_fused_speed_is_several_times_better_than_the_wheel_speed() -> None:
    v, out = drive(0.05, 40.0, accel=0.3, v0=5.0)
    err = out[1000:, 0] - v[1000:]
    assert abs(err.mean()) < 0.005
    assert err.std() < 0.3 * 0.02  # against the wheel speed's own 0.02 m/s


def test_raw_passes_the_readings_through() -> None:
    ego = EgoMotion(SensingParams(), DT, raw=True)
    ego.step(12.34, -0.56)
    assert (ego.v_mps, ego.a_mps2, ego.a_smooth_mps2) == (12.34, -0.56, -0.56)


def test_below_the_coarse_speed_it_does_not_go_negative_and_settles_at_rest() -> None:
    ego = EgoMotion(SensingParams(), DT)
    ego.start(0.5, -0.5)
    for _ in range(300):
        ego.step(0.0, 0.04)  # standing; the accelerometer's bias says it creeps forward
        assert ego.v_mps >= 0.0
    assert ego.v_mps < 0.02


def test_a_non_finite_reading_is_skipped_not_kept() -> None:
    """One NaN from the accelerometer or the wheel speed used to stay in the filter for good
    (bias NaN, speed clamped to 0)."""
    ego = EgoMotion(SensingParams(), DT)
    ego.start(20.0, 0.0)
    for k in range(300):
        bad = k in (100, 200)
        ego.step(float("nan") if bad and k == 200 else 20.0, float("inf") if k == 100 else 0.0)
        assert np.isfinite([ego.v_mps, ego.a_mps2, ego.bias_mps2, ego.a_smooth_mps2]).all()
    assert ego.v_mps == pytest.approx(20.0, abs=0.01) and abs(ego.bias_mps2) < 0.01


def test_the_low_level_loop_never_sends_nan() -> None:
    from platoon.agent.lowlevel import LowLevelController, LowLevelParams

    ll = LowLevelController(LowLevelParams(), DT)
    ll.step(0.5, 0.4, 20.0)
    for a_des, a, v in (
        (0.5, float("nan"), 20.0),
        (0.5, 0.4, float("nan")),
        (float("inf"), 0.0, 20.0),
    ):
        thr, brk = ll.step(a_des, a, v)
        assert np.isfinite([thr, brk]).all() and 0.0 <= thr <= 1.0 and brk >= 0.0
