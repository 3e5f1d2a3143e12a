"""The benchmarks' floor agent (``benchmarks/floor_agent.py``) keeps up with the agent it stands
in for: it still joins a process-backend run, speaks its whole lockstep protocol and drives the
cars by what it replays. Speed itself is never asserted."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from platoon.agent import can_io

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
FIELDS = ("x_m", "v_mps", "a_mps2", "throttle", "brake_mps2", "a_des_mps2", "mode")


def test_floor_agents_replay_a_real_run_tick_for_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    """3 vehicles, 2 simulated seconds: a real lockstep run, then floor agents replaying it,
    with vehicle 2 told to brake at 2 m/s^2 from tick 100 on. The floor run completes the same
    ticks; vehicles 0 and 1 (replayed as they were) and vehicle 2 until tick 100 have the real
    run's trace bit for bit; after it vehicle 2 brakes as its replay says, which no real agent
    would have done."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import process_sim

    real_info, real = process_sim.lockstep_run(3, 2.0)
    k0 = 100
    told = dataclasses.replace(
        real.trace,
        throttle=real.trace.throttle.copy(),
        brake_mps2=real.trace.brake_mps2.copy(),
    )
    told.throttle[k0:, 2] = 0.0
    told.brake_mps2[k0:, 2] = 2.0
    floor_info, floor = process_sim.lockstep_run(
        3, 2.0, replay_of=dataclasses.replace(real, trace=told)
    )

    assert real_info["agents"] == "real" and floor_info["agents"] == "floor"
    assert floor.steps == real.steps == 200 and floor_info["sim_s"] == real_info["sim_s"] == 2.0
    assert not floor.collision and floor_info["lockstep_bsm_waits_timed_out"] == 0
    a, b = real.trace, floor.trace
    for f in FIELDS:
        assert np.array_equal(getattr(a, f)[:, :2], getattr(b, f)[:, :2]), f
    for f in ("x_m", "v_mps", "a_mps2"):  # the state at tick k0 is sensed before its command
        assert np.array_equal(getattr(a, f)[: k0 + 1, 2], getattr(b, f)[: k0 + 1, 2]), f
    assert np.array_equal(a.throttle[:k0, 2], b.throttle[:k0, 2])
    assert np.array_equal(a.a_des_mps2, b.a_des_mps2) and np.array_equal(a.mode, b.mode)
    brake = can_io.quantize(can_io.BRAKE_CMD, "PCMD", 2.0)
    assert np.all(b.brake_mps2[k0:, 2] == brake) and np.all(b.throttle[k0:, 2] == 0.0)
    assert b.v_mps[-1, 2] < a.v_mps[-1, 2] - 0.5  # (0.95 m/s in the real run at 2 s)
