"""Leader profiles: CSV checks and repairs, the smooth replay of a trace, scenarios."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon.errors import InputError
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import SimConfig
from platoon.sim.outputs.metrics import summarize
from platoon.sim.scene.profiles import (
    BrakingLeader,
    SinusoidLeader,
    TraceLeader,
    read_speed_profile,
)
from platoon.sim.scene.scenarios import Scenario, make_scenario
from platoon.sim.world.world import World
from tests.conftest import DATA, sim_config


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
        (ten_hz(100, {k: "" for k in range(40, 90)}), r"lines 42-91: no valid speed for 5 s"),
        (ten_hz(30, {k: "nan" for k in range(10, 21)}), "no valid speed for 1.1 s"),
        ("time_s,speed_mps\n0,1\n1,\n2,\n3,1\n4,1\n", "no valid speed for 2 s"),  # 1 Hz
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
    assert prof.longest_gap_s == pytest.approx(0.4)  # 1.9 s to 2.4 s, 10 Hz: 0.4 s missing
    assert prof.warning() == (
        f"leader profile {p}: filled 7 missing or invalid samples by interpolation (longest "
        "gap 0.4 s); dropped 1 repeated time stamps (the first kept)"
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
    p.write_text(ten_hz(30, {k: "" for k in range(12, 22)}))  # 1.1 s to 2.2 s: 1 s missing
    prof = read_speed_profile(p)
    assert prof.filled == 10 and prof.longest_gap_s == pytest.approx(1.0)


def test_one_missing_second_of_a_1_hz_drive_cycle_is_filled(tmp_path: Path) -> None:
    """A hole is the time without a valid speed beyond the recording's own sampling."""
    p = tmp_path / "cycle.csv"
    p.write_text("time_s,speed_mps\n0,0\n1,1.5\n2,\n3,4.2\n4,5\n")
    prof = read_speed_profile(p)
    assert prof.filled == 1 and prof.longest_gap_s == pytest.approx(1.0)
    p.write_text("time_s,speed_mps\n0,0\n1,1.5\n2,\n3,nan\n4,5\n5,5\n")
    with pytest.raises(InputError, match="no valid speed for 2 s"):
        read_speed_profile(p)


def replay(lead: TraceLeader, dt: float, steps: int) -> tuple[np.ndarray, ...]:
    """(t, x, v, a) after each of ``steps`` steps of dt, as the world steps a leader."""
    out = []
    for k in range(steps):
        lead.step(k * dt, dt)
        out.append(((k + 1) * dt, lead.x_m, lead.v_mps, lead.accel_mps2))
    return tuple(np.asarray(c) for c in zip(*out, strict=True))


def udds(duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    prof = read_speed_profile(DATA / "epa_udds.csv")
    sel = slice(None) if duration_s is None else prof.t_s <= duration_s
    return prof.t_s[sel], prof.v_mps[sel]


def test_replay_integral_is_the_hermite_cubics() -> None:
    """PCHIP through (0, 0), (1, 2), (3, 2): its end slopes are scipy's three-point formula
    (d0 = 8/3 m/s^2 here; d1 = 0: the speed levels off). A Hermite cubic's integral over an
    interval h is h (v0 + v1) / 2 + h^2 (d0 - d1) / 12: 1 + 2/9 m; then 4 m at 2 m/s and, past
    the last sample, the speed held for 1 s: 2 m."""
    lead = TraceLeader(np.array([0.0, 1.0, 3.0]), np.array([0.0, 2.0, 2.0]))
    assert lead.accel_mps2 == pytest.approx(8.0 / 3.0)
    _, x, v, a = replay(lead, 0.01, 400)
    assert x[-1] == pytest.approx(1.0 + 2.0 / 9.0 + 4.0 + 2.0, abs=1e-9)
    assert v[-1] == 2.0 and a[-1] == 0.0
    assert v[99] == pytest.approx(2.0, abs=1e-12) and a[99] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.skipif(not DATA.exists(), reason="shared/data is not beside this checkout")
@pytest.mark.parametrize("name", ["epa_udds.csv", "openacc_zalazone_handling16_leader.csv"])
def test_replay_passes_through_every_sample(name: str) -> None:
    prof = read_speed_profile(DATA / name)
    lead = TraceLeader(prof.t_s, prof.v_mps)
    t0 = prof.t_s[0]
    got = np.asarray([lead.state(t - t0)[1] for t in prof.t_s])
    assert np.max(np.abs(got - prof.v_mps)) < 1e-9


@pytest.mark.skipif(not DATA.exists(), reason="shared/data is not beside this checkout")
def test_replay_of_a_drive_cycle_is_a_smooth_motion() -> None:
    """The EPA UDDS (1 Hz, a stop every minute or two), replayed at 100 Hz: speed never below
    zero; position the integral of speed (trapezoids of 1 ms: their error, h^2/12 times the
    jerk, integrated over 300 s, is under 1e-4 m); acceleration the derivative of speed (a
    centred difference of +-10 us: off by at most the jump in jerk at a sample, under 12 m/s^3,
    times h / 4) and continuous: from one 10 ms step to the next it changes by a tenth of what
    the piecewise-linear replay jumped at the samples (the secants' differences, 1.5 m/s^2)."""
    t, v = udds(300.0)
    lead = TraceLeader(t, v)
    dt = 0.01
    ts, x, vs, a = replay(lead, dt, round(300.0 / dt))
    assert vs.min() >= 0.0
    assert np.isclose(vs.min(), 0.0) and vs.max() > 15.0  # stops and a fast stretch
    fine = np.linspace(0.0, 300.0, 300_001)
    v_fine = np.asarray([lead.state(s)[1] for s in fine])
    assert v_fine.min() >= 0.0
    x_trapz = np.concatenate([[0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * 1e-3)])
    assert np.max(np.abs(x - x_trapz[10::10])) < 1e-4
    # (up to the last step: at t = 300 s the cut trace ends and its last speed is held)
    ts, a = ts[:-1], a[:-1]
    h = 1e-5
    a_fd = np.asarray([(lead.state(s + h)[1] - lead.state(s - h)[1]) / (2 * h) for s in ts])
    assert np.max(np.abs(a_fd - a)) < 1e-4
    linear_jump = np.max(np.abs(np.diff(np.diff(v) / np.diff(t))))
    assert linear_jump > 1.0
    assert np.max(np.abs(np.diff(a))) < 0.1 * linear_jump
    assert np.max(np.abs(a)) > 1.0  # a real drive, not a flat line


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0.05, 2.0), st.floats(0.0, 30.0)), min_size=2, max_size=30))
def test_replay_stays_between_the_samples(points: list[tuple[float, float]]) -> None:
    """Any non-negative trace: on every interval the replayed speed stays within its two
    samples (PCHIP's shape preservation), so never below zero and no overshoot at a stop."""
    t = np.cumsum([p[0] for p in points])
    v = np.asarray([p[1] for p in points])
    lead = TraceLeader(t, v)
    for k in range(len(t) - 1):
        lo, hi = min(v[k], v[k + 1]), max(v[k], v[k + 1])
        for s in np.linspace(t[k], t[k + 1], 21) - t[0]:
            assert lo - 1e-9 <= lead.state(float(s))[1] <= hi + 1e-9


@pytest.mark.skipif(not DATA.exists(), reason="shared/data is not beside this checkout")
def test_the_leaders_accelerometer_reads_the_replayed_motion() -> None:
    """What the world hands the leader's agent is the replay's true acceleration through the
    leader car's accelerometer model, nothing else: with CAN sensors (no noise) it is the
    derivative itself; with noisy ones it differs by the sensor's bias and white noise only
    (0.03 m/s^2, sensors.py), no lag (a filtered estimate on a drive cycle errs by tenths)."""
    t, v = udds(120.0)
    dt = 0.01
    for mode in ("can", "noisy"):
        cfg = SimConfig(vehicles=2, sensors=mode)
        lead = TraceLeader(t, v)
        world = World(cfg, Scenario("udds", lead, 120.0, float(v[0])))
        resid = []
        for k in range(round(120.0 / dt)):
            world.sense(k)
            resid.append(world.meas_a[0] - lead.state(k * dt)[2])
            world.end_of_step(k)  # (the record's chunk goes as in a run)
            world.advance(k)
        r = np.asarray(resid)
        if mode == "can":
            assert np.max(np.abs(r)) < 1e-12
        else:
            bias = world.car_sensors[0].accel_bias_mps2
            assert np.mean(r) == pytest.approx(bias, abs=0.002)
            assert np.std(r) == pytest.approx(0.03, rel=0.05)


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


@pytest.mark.skipif(not DATA.exists(), reason="shared/data is not beside this checkout")
def test_behind_a_1hz_cycle_follower_1_gains_from_cacc() -> None:
    """The first follower behind the EPA UDDS's first 300 s: CACC's rms spacing error over
    ACC's. With the piecewise-linear replay (and the leader's causal acceleration estimate in
    its BSM) it was 0.602; replayed smoothly, with the leader's accelerometer reading its
    motion, 0.506. CAN-quantised noise-free sensors make the run deterministic (the seed only
    draws noise): with the default noisy ones 300 s is too short to tell, the ratio spreads
    0.62-0.71 before and 0.56-0.71 after over five seeds (the whole 1369 s cycle, 8 cars, three
    seeds: 0.645-0.652 before, 0.528-0.554 after; minutes to run)."""
    rms = {}
    for controller in ("acc", "cacc"):
        cfg = sim_config(
            vehicles=2, controller=controller, duration_s=300.0, sensors="can", sign=False,
            leader_profile=str(DATA / "epa_udds.csv"),
        )  # fmt: skip
        s = summarize(run_inproc(cfg))
        assert not s.collision
        rms[controller] = s.followers[0].rms_spacing_error_m
    assert rms["cacc"] / rms["acc"] < 0.55
