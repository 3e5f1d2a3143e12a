"""The paper's qualitative results and the issue's platoon goals, as measured numbers."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.metrics import l2_norms
from platoon.sim.scene.profiles import BrakingLeader
from platoon.sim.scene.scenarios import Scenario, paper_idm
from tests.conftest import run_summary, sim_config


@pytest.mark.parametrize("headway", [1.0, 0.6])
def test_cacc_halves_the_time_gap_error_of_acc(headway: float) -> None:
    """Paper, Figs. 3-4 and 11-12: CACC keeps the time headway much better than ACC."""
    acc = run_summary(vehicles=2, controller="acc", headway_s=headway)
    cacc = run_summary(vehicles=2, controller="cacc", headway_s=headway)
    assert not acc.collision and not cacc.collision
    e_acc = acc.followers[0].rms_time_gap_error_s
    e_cacc = cacc.followers[0].rms_time_gap_error_s
    # Measured with CAN-quantised sensors (0.1 m radar range, 20 Hz scans, 50 Hz commands):
    # ACC 0.0167 / 0.0172 s, CACC 0.0029 / 0.0029 s at h = 1.0 / 0.6 s (exact sensors: CACC
    # 0.0005 s). The bar: at most half.
    assert e_cacc <= 0.5 * e_acc


@pytest.mark.parametrize("scenario", ["paper-idm", "urban", "sinusoid", "braking"])
def test_eight_vehicle_cacc_is_string_stable_without_collision(scenario: str) -> None:
    s = run_summary(vehicles=8, scenario=scenario, headway_s=0.6, sign=False)
    assert not s.collision
    assert s.min_gap_m > 1.0
    assert s.string_stable, s.amplification_l2_accel


@pytest.mark.parametrize("profile", ["epa_udds.csv", "openacc_zalazone_handling16_leader.csv"])
def test_eight_vehicle_cacc_on_recorded_leaders(profile: str, data_dir: Path) -> None:
    # Unsigned BSMs (in-process only): the control law's test; the signatures' checks are the
    # V2V tests' (and they cost a fifth of the run). The EPA cycle's first 700 s hold its
    # highway stretch (25 m/s) and a dozen stops; the whole 1369 s took a minute here.
    s = run_summary(
        vehicles=8, leader_profile=str(data_dir / profile), headway_s=0.6, sign=False,
        duration_s=700.0 if profile == "epa_udds.csv" else None,
    )  # fmt: skip
    assert not s.collision
    assert s.string_stable, s.amplification_l2_accel


def smoothed_rms_accel(t: np.ndarray, v: np.ndarray, window_s: float = 1.0) -> float:
    """RMS of the acceleration of a speed trace after a centred moving average of window_s
    (the measure of shared/data/README.md, applied alike to the real cars and to ours)."""
    dt = float(np.median(np.diff(t)))
    a = np.gradient(v, t)
    n = max(1, round(window_s / dt))
    a_s = np.convolve(a, np.ones(n) / n, mode="same")
    return float(np.sqrt(np.mean(a_s**2)))


def test_behind_the_openacc_leader_the_disturbance_shrinks(data_dir: Path) -> None:
    """Real commercial ACC cars grew the RMS acceleration 2.5x from the first to the ninth car;
    nine of ours at h = 0.6 s shrink it: ||a_8|| / ||a_1|| <= 1."""
    import csv

    with open(data_dir / "openacc_zalazone_handling16_short_platoon.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in rows])
    first = np.array([float(r["speed_mps"]) for r in rows])
    ninth = np.array([float(r["v10_mps_AUDI_A4"] or "nan") for r in rows])
    ok = np.isfinite(ninth)
    real = smoothed_rms_accel(t[ok], ninth[ok]) / smoothed_rms_accel(t[ok], first[ok])
    assert real == pytest.approx(2.5, abs=0.15)  # the data README's measurement

    r = run_inproc(
        sim_config(
            vehicles=9,
            headway_s=0.6,
            leader_profile=str(data_dir / "openacc_zalazone_handling16_leader.csv"),
            sign=False,
        )
    )
    assert not r.collision
    norms = l2_norms(r.trace.a_mps2, 0.01)
    assert norms[8] / norms[1] <= 1.0  # measured 0.87
    ours = smoothed_rms_accel(r.trace.t_s, r.trace.v_mps[:, 8]) / smoothed_rms_accel(
        r.trace.t_s, r.trace.v_mps[:, 0]
    )
    assert ours < 1.0


def idm_leader_csv(folder: Path) -> Path:
    """The paper-idm leader's speed as a 10 Hz CSV trace (how the SUMO/Plexe runs were fed)."""
    sc = paper_idm(0, 0.01)
    lines = ["time_s,speed_mps", "0.0,0.0"]
    for k in range(round(sc.duration_s / 0.01)):
        sc.leader.step(k * 0.01, 0.01)
        if (k + 1) % 10 == 0:
            lines.append(f"{(k + 1) * 0.01:.2f},{sc.leader.v_mps:.6f}")
    path = folder / "idm_leader.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


PLEXE_WORST_E_M = 0.66  # Plexe's Ploeg CACC on this trace (core issue)
SUMO_WORST_E_M = 15.0  # SUMO 1.28's CACC


def test_ahead_of_sumo_and_plexe_on_an_idm_leader_trace(tmp_path: Path) -> None:
    """8 cars, h = 0.6 s, 10 Hz V2V, the paper-idm leader replayed from a 10 Hz trace: SUMO's
    CACC errs by 15 m, Plexe's Ploeg CACC by 0.66 m (noise-free, both). Ours, with noisy
    sensors, over three seeds: at most half Plexe's worst spacing error in every run (measured
    0.18-0.23 m: the margin to the goal, 0.10 m, is twice the seeds' spread), string stable.
    On the follower-to-follower L2 ratio it does not beat Plexe's 0.989: noise-free it ties
    (0.989), and each car's own sensor noise adds about 0.3 % of acceleration energy
    (0.990-0.993); that figure is not claimed."""
    csv_path = idm_leader_csv(tmp_path)
    worst = []
    for seed in (0, 1, 2):
        s = run_summary(
            vehicles=8, headway_s=0.6, bsm_hz=10.0, leader_profile=str(csv_path), seed=seed
        )
        assert not s.collision and s.string_stable, s.amplification_l2_accel
        worst.append(max(f.max_abs_spacing_error_m for f in s.followers))
    assert max(worst) <= 0.5 * PLEXE_WORST_E_M
    spread = max(worst) - min(worst)
    assert 0.5 * PLEXE_WORST_E_M - max(worst) > spread  # the margin is not the noise's


def test_runs_are_deterministic() -> None:
    kw = dict(vehicles=4, scenario="urban", seed=3, loss=0.2, burst_len=4.0, latency_ms=50.0)
    a = run_summary(duration_s=120.0, **kw)  # type: ignore[arg-type]
    b = run_summary(duration_s=120.0, **kw)  # type: ignore[arg-type]
    assert msgspec.structs.replace(a, timing=b.timing) == b  # all but the wall clock


def test_bursty_loss_and_latency_no_collision() -> None:
    s = run_summary(vehicles=8, headway_s=0.6, loss=0.2, burst_len=4.0)
    assert not s.collision
    assert s.v2v.loss_ratio == pytest.approx(0.2, abs=0.05)


def test_latency_and_jitter_reach_the_summary() -> None:
    """100 ms +- 20 ms of uniform jitter: the delivered latencies' median is 100 ms and their
    99th percentile 100 + 0.98 x 20 = 119.6 ms (the uniform distribution's), measured over the
    run's 5,000-odd BSMs (their sampling spread: about 0.3 ms at the median) and read from the
    latencies' histogram (within 1.2 %: platoon.histogram)."""
    s = run_summary(vehicles=8, headway_s=0.6, latency_ms=100.0, jitter_ms=20.0)
    assert not s.collision
    assert s.v2v.latency_ms_p50 == pytest.approx(100.0, abs=0.3 + 0.012 * 100.0)
    assert s.v2v.latency_ms_p99 == pytest.approx(119.6, abs=0.3 + 0.012 * 119.6)


def test_v2v_blackout_degrades_to_dcacc_and_back() -> None:
    """The blackout comes as the command line gives it, a fault spec; the simulator turns it
    into the radios' blackout. The followers degrade to CACC on their radar's estimate."""
    s = run_summary(vehicles=8, headway_s=0.6, faults=["v2v-blackout:20-25"])
    assert not s.collision
    mode = [e for e in s.events if e.kind == "mode" and e.t_s > 1.0]
    to_acc = [e for e in mode if e.detail == "cacc -> dcacc" and e.reason == "bsm stale"]
    back = [e for e in mode if e.detail == "dcacc -> cacc" and e.reason == "v2v"]
    assert {e.vehicle for e in to_acc} == set(range(1, 8)) == {e.vehicle for e in back}
    # Stale after 0.5 s without a BSM; back with the first BSM after the blackout.
    assert all(20.3 <= e.t_s <= 20.6 for e in to_acc)
    assert all(25.0 <= e.t_s <= 25.3 for e in back)


def test_cacc_engages_on_the_first_bsm_not_before() -> None:
    """The simulator starts the platoon formed, but nothing is made up: every follower is in
    ACC until its predecessor's first BSM (made at 0, heard at the next step), then CACC."""
    s = run_summary(vehicles=4, scenario="sinusoid", duration_s=2.0, latency_ms=100.0)
    first = {e.vehicle: e for e in s.events if e.kind == "mode"}
    assert {v: e.detail for v, e in first.items()} == {i: "acc -> cacc" for i in (1, 2, 3)}
    assert all(e.t_s == pytest.approx(0.1, abs=0.011) for e in first.values())


def test_inproc_kill_agent_the_follower_falls_back_at_once() -> None:
    s = run_summary(vehicles=8, headway_s=0.6, duration_s=40.0, faults=["kill-agent:3@30"])
    assert not s.collision
    left = [e for e in s.events if e.vehicle == 4 and e.detail == "cacc -> dcacc"]
    assert left and left[0].t_s == 30.0 and left[0].reason == "predecessor gone"


STEADY_RMS_GOAL_MPS2 = 0.05


def steady_cruise(controller: str, seed: int) -> np.ndarray:
    """8 cars behind a leader at a constant 100 km/h, noisy sensors; RMS acceleration of every
    follower over 20-40 s (after the filters' start)."""
    v = 27.8
    sc = Scenario("steady", BrakingLeader(v, 8.0, 1e9), 40.0, v)
    r = run_inproc(sim_config(vehicles=8, controller=controller, seed=seed), scenario=sc)
    sel = r.trace.t_s >= 20.0
    return np.sqrt(np.mean(r.trace.a_mps2[sel, 1:] ** 2, axis=0))


def test_steady_following_is_smooth_with_noisy_sensors() -> None:
    """Today's followers oscillated at 0.7 Hz with an RMS acceleration of 0.11 m/s^2 at a
    constant leader speed, from the radar's 0.1 m quantisation alone. With the sensors' real
    noise on and the filters in, CACC stays under 0.05 m/s^2 at every follower of 8, in each of
    three seeds (measured 0.019-0.026); the margin to the goal is several times the spread."""
    rms = np.array([steady_cruise("cacc", seed) for seed in (0, 1, 2)])
    assert rms.max() <= STEADY_RMS_GOAL_MPS2
    assert STEADY_RMS_GOAL_MPS2 - rms.max() > 3 * (rms.max(axis=1) - rms.max(axis=1).min()).max()


def test_steady_following_on_the_paper_idm_leader() -> None:
    """The issue's own measurement: paper-idm, the leader at constant speed from 12 to 24 s,
    follower 1 (0.11 m/s^2 on today's code): under 0.05 in CACC and ACC alike."""
    for controller in ("cacc", "acc"):
        r = run_inproc(sim_config(vehicles=2, controller=controller))
        sel = (r.trace.t_s >= 12.0) & (r.trace.t_s <= 24.0)
        assert np.sqrt(np.mean(r.trace.a_mps2[sel, 1] ** 2)) <= STEADY_RMS_GOAL_MPS2, controller


def test_no_launch_behind_a_stopped_leader() -> None:
    """The braking scenario: the leader brakes at 8 m/s^2 to a stop. Today's followers then
    launched at up to 3.2 m/s^2 to close the 1-1.4 m left beyond the standstill distance; now
    every one that has stopped stays stopped, and none accelerates once the leader stands."""
    r = run_inproc(sim_config(vehicles=8, scenario="braking", headway_s=0.6))
    tr = r.trace
    assert not r.collision
    t_stop = tr.t_s[np.nonzero(tr.v_mps[:, 0] == 0.0)[0][0]]
    after = tr.t_s > t_stop + 0.5
    assert np.max(tr.a_mps2[after, 1:]) <= 0.0
    assert np.min(tr.gap_m[:, 1:]) >= 2.0 - 0.1  # never closer than the standstill distance
