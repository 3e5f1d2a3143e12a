"""Leader profiles: CSV checks, replay kinematics, causal acceleration, scenarios."""

from pathlib import Path

import numpy as np
import pytest

from platoon.errors import InputError
from platoon.sim.profiles import (
    BrakingLeader,
    CausalAccelEstimator,
    SinusoidLeader,
    TraceLeader,
    read_speed_profile,
)
from platoon.sim.scenarios import make_scenario

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "empty"),
        ("time_s,speed_mps\n", "at least two"),
        ("t,v\n0,1\n1,2\n", "header"),
        ("time_s,speed_mps\n0,1\n1,abc\n", "not a number"),
        ("time_s,speed_mps\n0,1\n1,nan\n", "finite"),
        ("time_s,speed_mps\n0,1\n2,1\n1,1\n", "does not increase"),
        ("time_s,speed_mps\n0,1\n1,1\n1,1\n", "does not increase"),
        ("time_s,speed_mps\n0,1\n1,-2\n", "negative speed"),
    ],
)
def test_bad_profiles_are_rejected_with_a_reason(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "lead.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=problem):
        read_speed_profile(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_speed_profile(tmp_path / "nope.csv")


def test_gnss_noise_at_standstill_reads_as_zero(tmp_path: Path) -> None:
    p = tmp_path / "lead.csv"
    p.write_text("time_s,speed_mps,extra\n0,0.0,1\n0.1,-0.02,1\n0.2,0.5,1\n")
    _, v = read_speed_profile(p)
    assert v.tolist() == [0.0, 0.0, 0.5]


def test_trace_replay_is_exact_integral_of_linear_speed() -> None:
    t = np.array([0.0, 1.0, 3.0])
    v = np.array([0.0, 2.0, 2.0])
    lead = TraceLeader(t, v, 0.01)
    for k in range(400):
        lead.step(k * 0.01, 0.01)
    # 0..1 s: 1 m (ramp), 1..3 s: 4 m, 3..4 s: last speed held, 2 m
    assert lead.x_m == pytest.approx(7.0, abs=1e-9)
    assert lead.v_mps == pytest.approx(2.0)


def test_causal_estimate_has_no_look_ahead() -> None:
    """Changing the trace after time T leaves every estimate up to T unchanged."""
    t = np.arange(0, 20.0, 0.1)
    v1 = 10 + np.sin(t)
    v2 = v1.copy()
    v2[t > 10.0] += 3.0
    out = []
    for v in (v1, v2):
        lead = TraceLeader(t, v, 0.01)
        est = []
        for k in range(1500):
            lead.step(k * 0.01, 0.01)
            est.append(lead.accel_mps2)
        out.append(np.asarray(est))
    k_T = round(10.0 / 0.01) - 1  # the step that ends at t = 10 s
    assert np.array_equal(out[0][:k_T], out[1][:k_T])
    assert not np.array_equal(out[0], out[1])


def test_causal_estimate_tracks_a_smooth_acceleration() -> None:
    """v = 10 + sin(0.5 t): the estimate is 0.5 cos(0.5 t) delayed by the filter's group delay
    (scipy's group_delay of the Butterworth, plus half a sample for the backward difference)."""
    from scipy import signal

    dt, w = 0.01, 0.5
    est = CausalAccelEstimator(dt)
    ts = np.arange(0, 30, dt)
    a = np.asarray([est.step(10 + np.sin(w * x)) for x in ts])
    b, den = signal.butter(2, 1.5, fs=1 / dt)
    _, gd = signal.group_delay((b, den), w=[w * dt])
    delay = (gd[0] + 0.5) * dt
    assert 0.1 < delay < 0.2
    expected = w * np.cos(w * (ts - delay))
    assert np.max(np.abs(a[500:] - expected[500:])) < 2e-3


def test_analytic_leaders() -> None:
    s = SinusoidLeader(20.0, 2.0, 0.2, 0.0)
    for k in range(250):  # 2.5 s = half a period
        s.step(k * 0.01, 0.01)
    assert s.v_mps == pytest.approx(20.0, abs=1e-9)
    assert s.x_m == pytest.approx(20.0 * 2.5 + 2.0 * 2 / (2 * np.pi * 0.2), rel=1e-9)
    b = BrakingLeader(27.0, 8.0, 1.0)
    for k in range(600):
        b.step(k * 0.01, 0.01)
    assert b.v_mps == 0.0
    assert b.x_m == pytest.approx(27.0 + 27.0**2 / 16.0, abs=1e-9)


def test_paper_idm_profile_shape() -> None:
    sc = make_scenario("paper-idm", 0, 0.01)
    lead = sc.leader
    speeds = []
    for k in range(round(sc.duration_s / 0.01)):
        lead.step(k * 0.01, 0.01)
        speeds.append(lead.v_mps)
    v = np.asarray(speeds)
    assert v[2400] == pytest.approx(20 / 3.6, abs=0.05)  # 20 km/h before 25 s
    assert v[4900] == pytest.approx(25 / 3.6, abs=0.05)  # 25 km/h before 50 s
    assert v[-1] == 0.0 and np.all(v >= 0.0)


def test_urban_is_seeded_and_stop_and_go() -> None:
    def run(seed: int) -> np.ndarray:
        sc = make_scenario("urban", seed, 0.01)
        out = []
        for k in range(round(sc.duration_s / 0.01)):
            sc.leader.step(k * 0.01, 0.01)
            out.append(sc.leader.v_mps)
        return np.asarray(out)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    stops = np.sum((a[1:] == 0.0) & (a[:-1] > 0.0))
    assert stops >= 3  # several red lights in 300 s
    assert a.max() <= 60 / 3.6 + 0.1


@pytest.mark.skipif(not DATA.exists(), reason="shared/data is not beside this checkout")
def test_shipped_profiles_load() -> None:
    for name in ("epa_udds.csv", "openacc_zalazone_handling16_leader.csv"):
        t, v = read_speed_profile(DATA / name)
        assert t.size > 300 and v.min() >= 0.0
