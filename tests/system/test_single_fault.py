"""One fault at the worst moment (the issue's table, as regression): 8 cars behind a leader that
cruises at 25 m/s, speeds up at 2 m/s^2 for 3 s and then brakes at 9 m/s^2 to a stop (brake
onset at 22.9 s), seed 3, in-process. With the floor on, whatever headway is asked, the agents
hold the single-fault floor and no cell collides: the radio dropping at the onset or 0.1 s
after it, a radar (the first follower's, or the third's) dropping out then, or nothing. Each
keeps the margin measured when the floor was made (2.01-2.74 m; asserted: 2 m). Without the
floor the same fault collides, and the summary says what was given up."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import SimConfig
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Summary

ONSET_S = 22.9


@pytest.fixture(scope="module")
def hard_brake(tmp_path_factory: pytest.TempPathFactory) -> Path:
    t = np.round(np.arange(0.0, 40.0 + 1e-9, 0.01), 2)
    v = np.where(t < 19.9, 25.0, np.minimum(25.0 + 2.0 * (t - 19.9), 31.0))
    v = np.where(t < ONSET_S, v, np.maximum(0.0, 31.0 - 9.0 * (t - ONSET_S)))
    path = tmp_path_factory.mktemp("leader") / "hard_brake.csv"
    rows = "".join(f"{a:.2f},{b:.4f}\n" for a, b in zip(t, v, strict=True))
    path.write_text("time_s,speed_mps\n" + rows)
    return path


def run(profile: Path, headway: float, faults: list[str], floor: bool = True) -> Summary:
    base = SimConfig()
    up = msgspec.structs.replace(base.control.upper, headway_s=headway, headway_floor=floor)
    cfg = msgspec.structs.replace(
        base, vehicles=8, seed=3, leader_profile=str(profile), duration_s=40.0, faults=faults,
        control=msgspec.structs.replace(base.control, upper=up),
    )  # fmt: skip
    return summarize(run_inproc(cfg))


@pytest.mark.parametrize("headway", [0.2, 0.4])
@pytest.mark.parametrize(
    "faults",
    [[], ["v2v-blackout:22.9-40"], ["v2v-blackout:23-40"], ["radar-dropout:1@22.9-40"],
     ["radar-dropout:1@23-40"], ["radar-dropout:3@22.9-40"]],
)  # fmt: skip
def test_no_single_fault_at_the_worst_moment_collides(
    hard_brake: Path, headway: float, faults: list[str]
) -> None:
    s = run(hard_brake, headway, faults)
    assert not s.collision and s.min_gap_m >= 2.0, s.min_gap_m
    assert s.headway_held_max_s == 0.525 and s.promises_given_up == []


def test_without_the_floor_the_radio_lost_at_the_onset_collides(hard_brake: Path) -> None:
    s = run(hard_brake, 0.4, ["v2v-blackout:22.9-40"], floor=False)
    assert s.collision
    assert s.promises_given_up == ["string-stable", "single-fault"]


DATA = Path(__file__).parent / "data"
# The falsifier's worst cases so far (platoon-experiment falsify, 8 cars, the floor on): the
# leader's trace it wrote, the run's options, and the smallest gap it found.
WORST_CASES = [
    # 2,000 evaluations over none / v2v-blackout / radar-dropout, search seed 0: evaluation
    # 1534 of 2000, the smallest gap of the search.
    ("falsify_worst_leader.csv", 0.202, 6532, ["v2v-blackout:2.11-13.46"], 1.9166113654117156),
]


@pytest.mark.parametrize(("leader", "headway", "seed", "faults", "found_m"), WORST_CASES)
def test_the_falsifiers_worst_cases_keep_their_margin(
    leader: str, headway: float, seed: int, faults: list[str], found_m: float
) -> None:
    """Each replays to the gap the search found (the same code: the same number), and keeps
    at least it less 0.2 m once the code has moved on."""
    base = SimConfig()
    up = msgspec.structs.replace(base.control.upper, headway_s=headway)
    cfg = msgspec.structs.replace(
        base, vehicles=8, seed=seed, leader_profile=str(DATA / leader), faults=faults,
        control=msgspec.structs.replace(base.control, upper=up),
    )  # fmt: skip
    s = summarize(run_inproc(cfg))
    assert not s.collision and s.min_gap_m >= found_m - 0.2, s.min_gap_m
