"""platoon.sim.backends.pacing: a paced lockstep run keeps sim_t <= pace * wall_t, and a run slower
than its pace is never held back (a clock object, no sleeping)."""

from __future__ import annotations

import pytest

from platoon.sim.backends.pacing import Pacer


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        assert s > 0.0
        self.slept += s
        self.now += s


@pytest.mark.parametrize("pace", [0.5, 1.0, 2.0, 10.0])
def test_a_fast_run_is_held_to_its_pace(pace: float) -> None:
    clock = FakeClock()
    pacer = Pacer(pace, clock, clock.sleep)
    dt = 0.02
    for k in range(501):  # 10 s simulated, each step free
        pacer.wait(k * dt)
        assert k * dt <= pace * (clock.now - 100.0) + 1e-9
    assert clock.slept == pytest.approx(10.0 / pace)


def test_a_slow_run_is_not_hurried_nor_slowed_further() -> None:
    clock = FakeClock()
    pacer = Pacer(2.0, clock, clock.sleep)
    for k in range(100):
        pacer.wait(k * 0.01)
        clock.now += 0.02  # each step takes 20 ms of wall: 0.5 x real time, under its pace
    assert clock.slept == 0.0


def test_no_pace_never_sleeps_and_a_bad_pace_is_refused() -> None:
    clock = FakeClock()
    pacer = Pacer(None, clock, clock.sleep)
    for k in range(100):
        pacer.wait(k * 1.0)
    assert clock.slept == 0.0
    with pytest.raises(ValueError):
        Pacer(0.0)
