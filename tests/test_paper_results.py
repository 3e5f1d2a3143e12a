"""The paper's qualitative results and the issue's platoon goals, as measured numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from platoon.sim.inproc import run_inproc
from platoon.sim.metrics import l2_norms
from platoon.sim.scenarios import paper_idm
from tests.conftest import run_summary, sim_config


@pytest.mark.parametrize("headway", [1.0, 0.6])
def test_cacc_halves_the_time_gap_error_of_acc(headway: float) -> None:
    """Paper, Figs. 3-4 and 11-12: CACC keeps the time headway much better than ACC."""
    acc = run_summary(vehicles=2, controller="acc", headway_s=headway)
    cacc = run_summary(vehicles=2, controller="cacc", headway_s=headway)
    assert not acc["collision"] and not cacc["collision"]
    e_acc = acc["followers"][0]["rms_time_gap_error_s"]
    e_cacc = cacc["followers"][0]["rms_time_gap_error_s"]
    # Measured with CAN-quantised sensors (0.1 m radar range, 20 Hz scans, 50 Hz commands):
    # ACC 0.0167 / 0.0172 s, CACC 0.0029 / 0.0029 s at h = 1.0 / 0.6 s (exact sensors: CACC
    # 0.0005 s). The bar: at most half.
    assert e_cacc <= 0.5 * e_acc


@pytest.mark.parametrize("scenario", ["paper-idm", "urban", "sinusoid", "braking"])
def test_eight_vehicle_cacc_is_string_stable_without_collision(scenario: str) -> None:
    s = run_summary(vehicles=8, scenario=scenario, headway_s=0.6)
    assert not s["collision"]
    assert s["min_gap_m"] > 1.0
    assert s["string_stable"], s["amplification_l2_accel"]


@pytest.mark.parametrize("profile", ["epa_udds.csv", "openacc_zalazone_handling16_leader.csv"])
def test_eight_vehicle_cacc_on_recorded_leaders(profile: str, data_dir: Path) -> None:
    s = run_summary(vehicles=8, leader_profile=str(data_dir / profile), headway_s=0.6)
    assert not s["collision"]
    assert s["string_stable"], s["amplification_l2_accel"]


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
        )
    )
    assert not r.collision
    norms = l2_norms(r.trace.a_mps2, 0.01)
    assert norms[8] / norms[1] <= 1.0  # measured 0.87
    ours = smoothed_rms_accel(r.trace.t_s, r.trace.v_mps[:, 8]) / smoothed_rms_accel(
        r.trace.t_s, r.trace.v_mps[:, 0]
    )
    assert ours < 1.0


def test_ahead_of_sumo_and_plexe_on_an_idm_leader_trace(tmp_path: Path) -> None:
    """SUMO 1.28's CACC: worst spacing error 15 m; Plexe's Ploeg CACC: 0.66 m and a
    follower-to-follower L2 acceleration ratio of 0.989 (8 cars, h = 0.6 s, ideal 10 Hz V2V).
    Ours replays the paper-idm leader as a 10 Hz CSV trace."""
    sc = paper_idm(0, 0.01)
    lines = ["time_s,speed_mps", "0.0,0.0"]
    for k in range(round(sc.duration_s / 0.01)):
        sc.leader.step(k * 0.01, 0.01)
        if (k + 1) % 10 == 0:
            lines.append(f"{(k + 1) * 0.01:.2f},{sc.leader.v_mps:.6f}")
    csv_path = tmp_path / "idm_leader.csv"
    csv_path.write_text("\n".join(lines) + "\n")
    s = run_summary(vehicles=8, headway_s=0.6, bsm_hz=10.0, leader_profile=str(csv_path))
    worst_e = max(f["max_abs_spacing_error_m"] for f in s["followers"])
    follower_ratios = s["amplification_l2_accel"][1:]
    assert not s["collision"]
    assert worst_e < 0.66  # measured 0.07 m
    assert max(follower_ratios) < 0.989  # measured 0.988 at the last car, 0.978 at the second


def test_runs_are_deterministic() -> None:
    a = run_summary(vehicles=4, scenario="urban", seed=3, loss=0.2, burst_len=4.0, latency_ms=50.0)
    b = run_summary(vehicles=4, scenario="urban", seed=3, loss=0.2, burst_len=4.0, latency_ms=50.0)
    a.pop("timing"), b.pop("timing")
    assert a == b


def test_bursty_loss_and_latency_no_collision() -> None:
    for kw in ({"loss": 0.2, "burst_len": 4.0}, {"latency_ms": 100.0}):
        s = run_summary(vehicles=8, headway_s=0.6, **kw)
        assert not s["collision"]
        if "loss" in kw:
            assert s["v2v"]["loss_ratio"] == pytest.approx(0.2, abs=0.05)
        else:
            assert s["v2v"]["latency_ms_p50"] == pytest.approx(100.0)


def test_v2v_blackout_degrades_to_acc_and_back() -> None:
    s = run_summary(
        vehicles=8, headway_s=0.6, faults=["v2v-blackout:20-25"], blackouts=[(20.0, 25.0)]
    )
    assert not s["collision"]
    to_acc = [e for e in s["events"] if e["kind"] == "mode" and e["detail"] == "cacc -> acc"]
    back = [e for e in s["events"] if e["kind"] == "mode" and e["detail"] == "acc -> cacc"]
    assert {e["vehicle"] for e in to_acc} == set(range(1, 8)) == {e["vehicle"] for e in back}
    # Stale after 0.5 s without a BSM; back with the first BSM after the blackout.
    assert all(20.3 <= e["t_s"] <= 20.6 for e in to_acc)
    assert all(25.0 <= e["t_s"] <= 25.3 for e in back)


def test_inproc_kill_agent_the_follower_falls_back_at_once() -> None:
    s = run_summary(vehicles=8, headway_s=0.6, duration_s=40.0, faults=["kill-agent:3@30"])
    assert not s["collision"]
    left = [e for e in s["events"] if e["vehicle"] == 4 and e["detail"] == "cacc -> acc"]
    assert left and left[0]["t_s"] == 30.0
