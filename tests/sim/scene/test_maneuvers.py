"""The command line's maneuver specs (``platoon.sim.scene.maneuvers``)."""

from __future__ import annotations

import pytest

from platoon.errors import ConfigError
from platoon.sim.scene.maneuvers import ManeuverSpec, parse_maneuver


@pytest.mark.parametrize(
    ("spec", "want"),
    [
        ("join:7@2", ManeuverSpec("join", 7, 2.0)),
        ("join:7@2.5:front", ManeuverSpec("join", 7, 2.5, "front")),
        ("join:8@10:3", ManeuverSpec("join", 8, 10.0, "before", 3)),
        ("leave:3@12", ManeuverSpec("leave", 3, 12.0)),
        ("split:4@1", ManeuverSpec("split", 4, 1.0)),
        ("merge:4@1", ManeuverSpec("merge", 4, 1.0)),
    ],
)
def test_specs_parse_and_print_back(spec: str, want: ManeuverSpec) -> None:
    got = parse_maneuver(spec)
    assert got == want and parse_maneuver(str(got)) == got


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("hop:1@2", "expected one of join"),
        ("join:7", "expected join:ID@T"),
        ("join:x@2", "ID must be an integer"),
        ("join:7@nan", "T a time >= 0"),
        ("join:-1@2", "ID must be >= 0"),
        ("leave:3@2:front", "only a join takes a position"),
        ("join:7@2:middle", "POSITION is tail, front or the id"),
    ],
)
def test_a_bad_spec_says_what_is_wrong(spec: str, says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        parse_maneuver(spec)
