"""The lockstep driver's rounds (``platoon.sim.backends.driver``): where a round ends."""

from __future__ import annotations

import pytest

from platoon.sim.backends.driver import _round_end


@pytest.mark.parametrize(
    ("k", "period", "kills", "last"),
    [
        (0, 2, {}, 0),  # tick 0 is an answer tick: the agents' first command
        (1, 2, {}, 2),  # then rounds of two ticks, ending at the command tick
        (3, 2, {}, 4),
        (1, 1, {}, 1),  # in-process and real time: every tick
        (1, 2, {2: [3]}, 1),  # a kill at tick 2: the round ends before it
        (2, 2, {2: [3]}, 2),  # the round that starts at the kill is not cut
        (9, 2, {}, 10),
        (9, 4, {}, 10),  # the last tick ends a round wherever it falls
        (5, 4, {7: [1], 6: [2]}, 5),  # the first of two kills in the round counts
    ],
)
def test_a_round_ends_at_the_next_answer_tick_the_run_s_end_or_before_a_kill(
    k: int, period: int, kills: dict[int, list[int]], last: int
) -> None:
    assert _round_end(k, period, 10, kills) == last
