"""Leader profiles: CSV checks and repairs, replay kinematics, causal acceleration, scenarios."""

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


def ten_hz(n: int, holes: dict[int, str] | None = None) -> str:
    """A 10 Hz time_s,speed_mps CSV of n rows, v = 10 + sin(t); ``holes`` replaces the speed
    cell of some rows (row index -> cell text)."""
    holes = holes or {}
    lines = ["time_s,speed_mps"]
    for k in range(n):
        cell = holes.get(k, f"{10 + np.sin(0.1 * k):.4f}")
        lines.append(f"{0.1 * k:.1f},{cell}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "empty"),
        ("time_s,speed_mps\n", "at least two"),
        ("t,v\n0,1\n1,2\n", "header"),
        ("time_s,speed_mps\n0,1\n1,abc\n", "not a number"),
        ("time_s,speed_mps\n0,1\n1,inf\n", "finite"),
        ("time_s,speed_mps\n0,1\n2,1\n1,1\n", "goes backwards"),
        ("time_s,speed_mps\n0,1\n1,-2\n", "negative speed"),
        # Holes: nothing to interpolate from at either end; longer than 1 s.
        ("time_s,speed_mps\n0,1\n0.5,1\n1,nan\n", "no valid sample after"),
        ("time_s,speed_mps\n0,\n0.5,1\n1,1\n", "no valid sample before"),
        (ten_hz(100, {k: "" for k in range(40, 90)}), r"lines 42-91: no valid speed for 5.1 s"),
        (ten_hz(30, {k: "nan" for k in range(10, 20)}), "no valid speed for 1.1 s"),
        ("time_s,speed_mps\n0,1\n1,\n2,1\n", "no valid speed for 2 s"),  # 1 Hz: one is 2 s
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
    prof = read_speed_profile(p)
    assert prof.v_mps.tolist() == [0.0, 0.0, 0.5] and prof.warning() is None


def test_holes_up_to_a_second_and_repeated_stamps_are_repaired_and_counted(
    tmp_path: Path,
) -> None:
    """Empty cells, nan, NA, a row without a time stamp and a repeated time stamp: the valid
    samples stay as recorded, the invalid ones are left to the replay's interpolation, the
    repeat is dropped (the first row of a time stamp kept), and one line says so."""
    text = ten_hz(40, {5: "", 6: "nan", 20: "NA", 21: "", 22: "", 23: ""})
    lines = text.splitlines()
    lines.insert(12, lines[11].split(",")[0] + ",99.0")  # t = 1.0 again, another speed
    lines.insert(30, ",10.0")  # a row without a time stamp, after t = 2.7 s
    lines.append(",,")  # a spreadsheet's blank row: nothing
    p = tmp_path / "holes.csv"
    p.write_text("\n".join(lines) + "\n")
    prof = read_speed_profile(p)
    k = [i for i in range(40) if i not in (5, 6, 20, 21, 22, 23)]
    assert prof.t_s.tolist() == pytest.approx([0.1 * i for i in k])
    assert prof.v_mps.tolist() == [round(10 + np.sin(0.1 * i), 4) for i in k]  # 99 dropped
    assert (prof.filled, prof.repeated) == (7, 1)
    assert prof.longest_gap_s == pytest.approx(0.5)  # 1.9 s to 2.4 s
    assert prof.warning() == (
        f"leader profile {p}: filled 7 missing or invalid samples by interpolation (longest "
        "gap 0.5 s); dropped 1 repeated time stamps (the first kept)"
    )


def test_a_repeated_stamp_gives_way_to_a_valid_speed(tmp_path: Path) -> None:
    p = tmp_path / "lead.csv"
    p.write_text("time_s,speed_mps\n0,1\n0.5,\n0.5,2\n1,3\n")
    prof = read_speed_profile(p)
    assert prof.v_mps.tolist() == [1.0, 2.0, 3.0]
    assert (prof.filled, prof.repeated) == (0, 1)
    # ... also when a row without a time stamp comes between the two
    p.write_text("time_s,speed_mps\n0,1\n0.5,\n,7\n0.5,2\n1,3\n")
    prof = read_speed_profile(p)
    assert prof.t_s.tolist() == [0.0, 0.5, 1.0] and prof.v_mps.tolist() == [1.0, 2.0, 3.0]
    assert (prof.filled, prof.repeated) == (1, 1)


def test_a_gap_of_exactly_one_second_is_filled(tmp_path: Path) -> None:
    p = tmp_path / "lead.csv"
    p.write_text(ten_hz(30, {k: "" for k in range(12, 21)}))  # 1.1 s to 2.1 s
    prof = read_speed_profile(p)
    assert prof.filled == 9 and prof.longest_gap_s == pytest.approx(1.0)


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
        prof = read_speed_profile(DATA / name)
        assert prof.t_s.size > 300 and prof.v_mps.min() >= 0.0 and prof.warning() is None
