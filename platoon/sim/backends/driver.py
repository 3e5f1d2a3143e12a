"""The lockstep driver both backends share: it steps the world and asks a host for the agents'
answers.

A run is a sequence of rounds. A round senses ticks k..last one after the other; the ticks
before ``last`` need no answer (the cars hold their commands: an agent commands at 50 Hz, every
``Host.period`` ticks), so they advance at once; at ``last`` the host brings the agents' answers
for the whole round into the world (commands, heartbeats, target and link reports), and the
world advances over it. Per round:

1. for each tick t: the world senses the state (a collision is flagged here); an agent killed
   at t stops dead (``kill-agent`` fault: a ``fault`` event, the same text in both backends);
   the host frames what the cars' sensors read (``Host.sensed``);
2. ``Host.answer``: the agents act on the round and the world takes their answers;
3. ``Host.heard``: the BSMs on the air since the last round, into the recording;
4. the world ends the run at ``last`` (a collision or the end) or commits it;
5. ``Host.deliver``: BSMs sent during the round reach the radios that hear them;
6. the world advances over ``last``.

Rounds never straddle a kill: a round ends at the tick before one, so that the agent has run
every tick before it and none after. Pacing keeps simulated time at most ``pace`` times the
wall time (``platoon.sim.backends.pacing``); a real-time run is a run paced at 1.0 whose host
answers with whatever its agents have sent (``Host.period`` 1). Ctrl-C ends the run at the last
whole tick with an ``interrupted`` event; the run folder is still written.

One host per backend: ``platoon.sim.backends.inproc`` steps the agents' cores in this process,
``platoon.sim.backends.process`` talks to agent processes over Zenoh and CAN.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from platoon.cmdline import signals_deferred
from platoon.sim.backends.pacing import Pacer
from platoon.sim.config import faults
from platoon.sim.outputs.result import RunResult
from platoon.sim.world.world import World

PROGRESS_PERIOD_S = 0.5


class Host(Protocol):
    """The agents' side of a run, as the driver asks for it (one per backend)."""

    #: Ticks per round: a round ends where the agents' answers are needed.
    period: int

    def start(self) -> None:
        """The agents are up and ready for tick 0 (raises ``AgentError`` if one is not)."""

    def kill(self, vehicle: int, k: int) -> None:
        """Vehicle ``vehicle``'s agent stops dead at tick k: no more commands or BSMs."""

    def sensed(self, k: int) -> None:
        """Tick k's sensor readings are in the world: frame them for the cars' buses."""

    def answer(self, ticks: list[int]) -> None:
        """The agents act on the round's ticks; their answers go into the world (commands at
        the round's last tick, a heartbeat per tick)."""

    def heard(self, k: int) -> None:
        """The BSMs on the air since the last round (tick k), into the recording."""

    def deliver(self, k: int) -> None:
        """The BSMs the round's agents sent reach the radios that hear them."""

    def stop(self) -> None:
        """The run is over (or failed): stop the agents, keep their reports."""

    def result(self, wall_s: float) -> RunResult:
        """The run's result, after ``stop`` and the world's last chunk."""


def run_rounds(
    world: World,
    host: Host,
    progress: Callable[[float, float], None] | None = None,
    pace: float | None = None,
) -> RunResult:
    """Start the host, drive the world to its end, stop the host, and return the result.

    A failure anywhere stops the host (the agents' reports are kept) and leaves what was
    recorded readable (``Record.close``, the temporary chunk files discarded); it then raises.
    ``progress(sim_s, total_s)`` is called every simulated half second."""
    try:
        host.start()
        wall_s = drive(world, host, progress, pace)
    except BaseException:
        with signals_deferred():
            host.stop()
            world.rec.close()  # what was written stays readable
            world.rec.discard()
        raise
    # A signal after the last tick (a second Ctrl-C, a scheduler's repeated SIGTERM) waits:
    # the agents are stopped and their reports kept, the run is whole.
    with signals_deferred():
        host.stop()
        host.heard(world.k_done)  # the BSMs still on their way at the end
        world.finish()
    return host.result(wall_s)


def drive(
    world: World,
    host: Host,
    progress: Callable[[float, float], None] | None = None,
    pace: float | None = None,
) -> float:
    """The world's rounds until the end of the run, a collision or Ctrl-C; the wall time."""
    dt, steps, period = world.dt, world.steps, host.period
    kills: dict[int, list[int]] = {}
    for kill in faults(world.config).kills:
        kills.setdefault(round(kill.t_s / dt), []).append(kill.vehicle)
    pacer = Pacer(pace)
    every = max(1, round(PROGRESS_PERIOD_S / dt))
    shown = -1
    k = 0
    done = -1  # the last tick recorded whole (state, answers, commands)
    wall0 = time.perf_counter()
    try:
        while True:
            if progress is not None and k // every > shown:
                shown = k // every
                progress(k * dt, steps * dt)
            if pace is not None:
                pacer.wait(k * dt)
            last = _round_end(k, period, steps, kills)
            ticks = _sense_round(world, host, k, last, kills)
            t_end = ticks[-1]
            host.answer(ticks)
            host.heard(t_end)
            if world.end_of_step(t_end):
                done = t_end
                break
            host.deliver(t_end)
            world.advance(t_end)
            done = t_end
            k = t_end + 1
    except KeyboardInterrupt:
        # Ctrl-C: keep what ran (the run folder is still written), end at the last whole tick.
        world.event(max(done, 0), -1, "interrupted", "the run was stopped by the user")
        world.k_done = max(done, 0)
    return time.perf_counter() - wall0


def _round_end(k: int, period: int, steps: int, kills: dict[int, list[int]]) -> int:
    """The round from tick k ends at the next answer tick (a multiple of ``period``), at the
    end of the run, or before a kill, whichever comes first."""
    last = k if k % period == 0 else min(steps, k + period - k % period)
    for t in kills:
        if k < t <= last:
            last = min(last, t - 1)
    return last


def _sense_round(
    world: World, host: Host, k: int, last: int, kills: dict[int, list[int]]
) -> list[int]:
    """Sense ticks k..last (fewer at a collision), apply the kills due, frame each tick; the
    ticks before the last advance (the cars hold their commands over them)."""
    ticks: list[int] = []
    for t in range(k, last + 1):
        world.sense(t)
        for vehicle in kills.get(t, ()):
            host.kill(vehicle, t)
            world.event(t, vehicle, "fault", f"kill-agent {vehicle}")
        host.sensed(t)
        ticks.append(t)
        if world.collision or t == last:
            break
        world.advance(t)
    return ticks
