"""What an agent is told and what it tells the world: its run configuration as TOML (the car's
calibration in it), and the loop-jitter histogram of its report (the histogram itself:
tests/test_histogram.py)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.agent.core import AgentConfig
from platoon.agent.params import Calibration
from platoon.agent.protocol import (
    REPORT_DECODER,
    REPORT_ENCODER,
    AgentReport,
    AgentRunConfig,
    LoopJitter,
)
from platoon.config import decode_toml, to_toml
from platoon.errors import ConfigError
from platoon.histogram import BINS, BINS_PER_DECADE, MsHistogram
from platoon.v2v.neighbours import LinkStats

# Half a bin (2.3 %) on either side of the geometric centre.
HALF_BIN = 10.0 ** (0.5 / BINS_PER_DECADE) - 1.0


def jitter_of(samples: np.ndarray) -> LoopJitter:
    j = LoopJitter()
    for x in samples:
        j.add(float(x))
    return j


@pytest.mark.parametrize("q", [50.0, 90.0, 99.0, 99.9])
def test_percentiles_are_the_samples_within_half_a_bin(q: float) -> None:
    """A sleeping loop's jitter (log-normal around 0.1 ms, a tail to tens of ms): the
    histogram's percentile is numpy's within half a bin."""
    rng = np.random.default_rng(7)
    x = np.exp(rng.normal(np.log(0.1), 1.2, 100_000))
    want = float(np.percentile(x, q))
    got = jitter_of(x).percentile(q)
    assert got == pytest.approx(want, rel=HALF_BIN * 1.0001)


def test_bounded_and_merged_as_all_the_samples_together() -> None:
    """However many samples, however spread (0 to an hour), at most BINS bins; two
    loops' histograms merged are the histogram of both loops' samples."""
    rng = np.random.default_rng(3)
    a = np.concatenate([[0.0, 1e-9, 3.6e6], np.exp(rng.uniform(-15, 15, 50_000))])
    b = np.exp(rng.normal(0.0, 2.0, 20_000))
    ja, jb = jitter_of(a), jitter_of(b)
    assert len(ja.counts) <= BINS and max(ja.counts) == BINS - 1
    both = LoopJitter.merged([ja, jb])
    whole = jitter_of(np.concatenate([a, b]))
    assert both.counts == whole.counts and both.n == whole.n == a.size + b.size
    assert both.max_ms == whole.max_ms == 3.6e6
    assert both.percentile(100) == 3.6e6  # the last bin: at most the largest sample
    assert LoopJitter().percentile(99) is None and LoopJitter.merged([]).n == 0


def test_the_report_carries_it_through_json() -> None:
    j = jitter_of(np.array([0.05, 0.2, 0.2, 7.0]))
    report = AgentReport(
        vehicle=1, run_id="r", cycles=4, bsm_published=0, bsm_received_raw=0,
        lockstep_bsm_waits_timed_out=0, v2v=LinkStats(0, 0, MsHistogram(), 0, {}),
        deadline_misses=0, loop_jitter_ms_p99=j.percentile(99), loop_jitter_ms=j,
    )  # fmt: skip
    back = REPORT_DECODER.decode(REPORT_ENCODER.encode(report))
    # (four distinct samples, each alone in its bin: numpy's percentile exactly)
    assert back.loop_jitter_ms == j and back.loop_jitter_ms_p99 == np.percentile(
        [0.05, 0.2, 0.2, 7.0], 99
    )


def test_a_cars_calibration_round_trips_through_its_run_configurations_toml() -> None:
    """Every field of the calibration off its default, written as the TOML a car's file and a
    run folder hold, and read back: the same configuration, the calibration under
    [agent.calibration] (the table ``python -m platoon.sim.analysis.identification`` prints)."""
    cal = Calibration(
        actuator_tau_s=0.35, actuator_dead_time_s=0.05, low_level_tau_s=0.3, tracker_delay_s=0.45
    )
    cfg = AgentRunConfig(agent=AgentConfig(vehicle_id=2, predecessor=1, calibration=cal))
    text = to_toml(cfg)
    assert b"\n[agent.calibration]\n" in text
    back = decode_toml(text, AgentRunConfig, "veh-2.toml")
    assert back == cfg and back.agent.calibration == cal


@pytest.mark.parametrize(
    "line", ["actuator_tau_s = -0.1", "actuator_dead_time_s = nan", "tracker_delay_s = inf",
             "actuator_tau = 0.3"],
)  # fmt: skip
def test_a_calibration_is_finite_non_negative_lags_and_nothing_else(line: str) -> None:
    """A negative, nan or infinite lag (nan or inf would put nan into the floor's transfer
    functions) and a misspelt field are the configuration's error, naming the table."""
    text = f"[agent]\nvehicle_id = 1\n\n[agent.calibration]\n{line}\n"
    with pytest.raises(ConfigError, match=r"veh-1\.toml.*agent\.calibration"):
        decode_toml(text.encode(), AgentRunConfig, "veh-1.toml")
