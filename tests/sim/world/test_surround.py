"""The surroundings' records for the bird's-eye figure stay bounded however long the run."""

from __future__ import annotations

import pytest

from platoon.sim.world.surround import Thinned


@pytest.mark.parametrize("offered", [0, 1, 99, 100, 101, 12_345, 200_000])
def test_thinned_keeps_every_stride_th_item_and_at_most_its_cap(offered: int) -> None:
    """What stays is exactly the items at multiples of the stride, from the first, between
    half the cap and the cap once the cap was passed; ``skip`` counts like ``offer``."""
    kept = Thinned[int](100)
    for j in range(offered):
        if kept.due():
            kept.offer(j)
        else:
            kept.skip()
    assert kept.items == list(range(0, offered, kept.stride))
    assert len(kept.items) <= 100
    if offered > 100:
        assert len(kept.items) > 50 and kept.stride > 1
    else:
        assert kept.stride == 1
