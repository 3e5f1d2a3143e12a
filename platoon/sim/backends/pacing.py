"""Pacing a lockstep run for a person to watch: simulated time kept at most ``pace`` times the
wall time since the start, ``sim_t <= pace * wall_t`` (``pace`` 1.0 = real time, 2.0 = twice as
fast). A lockstep run that is slower than its pace is not hurried (it only never runs ahead).
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Pacer:
    """``wait(sim_s)`` sleeps until ``sim_s <= pace * (clock() - start)``; ``pace`` None: never.

    ``clock`` and ``sleep`` are the monotonic clock and ``time.sleep`` unless a test hands in
    others; the start is the first ``wait`` (the run's first tick, after the agents joined)."""

    def __init__(
        self,
        pace: float | None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if pace is not None and not pace > 0.0:
            raise ValueError(f"pace must be > 0 (got {pace})")
        self.pace = pace
        self._clock = clock
        self._sleep = sleep
        self._start: float | None = None
        self._sim0 = 0.0

    def wait(self, sim_s: float) -> None:
        if self.pace is None:
            return
        now = self._clock()
        if self._start is None:
            self._start, self._sim0 = now, sim_s
            return
        due = self._start + (sim_s - self._sim0) / self.pace
        if due > now:
            self._sleep(due - now)
