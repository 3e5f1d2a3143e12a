"""The road's geometry against closed forms: arcs are circles, clothoids turn by kappa s / 2."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from platoon.errors import ConfigError
from platoon.sim.scene.road import BUILTIN, Road, RoadSpec, Segment, read_road, road_spec


def test_an_arc_is_a_circle_of_its_radius() -> None:
    R = 250.0
    spec = RoadSpec(
        segment=[
            Segment("straight", 100.0),
            Segment("clothoid", 50.0, to_radius_m=R),
            Segment("arc", 300.0, radius_m=R),
            Segment("clothoid", 50.0),
        ]
    )
    road = Road(spec, 1000.0)
    # Heading after the clothoid: kappa L / 2; along the arc: + s / R.
    _, _, psi = road.pose(150.0)
    assert psi == pytest.approx(50.0 / R / 2, abs=1e-9)
    # Points of the arc lie on one circle of radius R (its centre from the arc's start).
    x0, y0, p0 = road.pose(150.0)
    cx, cy = x0 - R * math.sin(p0), y0 + R * math.cos(p0)
    for s in (180.0, 260.0, 449.0):
        x, y, p = road.pose(s)
        assert math.hypot(x - cx, y - cy) == pytest.approx(R, abs=2e-3)
        assert p == pytest.approx(p0 + (s - 150.0) / R, abs=1e-9)
        assert road.curvature(s) == pytest.approx(1.0 / R)
    # A lane 3.5 m to the left of the reference line is a circle of R - 3.5.
    for s in (200.0, 400.0):
        x, y, _ = road.pose(s, 3.5)
        assert math.hypot(x - cx, y - cy) == pytest.approx(R - 3.5, abs=2e-3)
    # On the clothoid the curvature grows linearly.
    assert road.curvature(125.0) == pytest.approx(0.5 / R, rel=0.05)


def test_the_straight_run_up_before_the_origin() -> None:
    road = Road(BUILTIN["s-curves"], 2000.0)
    x, y, psi = road.pose(-150.0, -5.25)
    assert (x, y, psi) == pytest.approx((-150.0, -5.25, 0.0))


def test_lanes_are_numbered_from_the_right() -> None:
    spec = BUILTIN["straight"]
    assert [spec.lane_center_m(j) for j in range(3)] == [-8.75, -5.25, -1.75]
    assert [spec.lane_of(d) for d in (-10.4, -7.1, -3.6, -0.1, 0.1, -11.0)] == [
        0,
        0,
        1,
        2,
        None,
        None,
    ]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('lanes = 3\n[[segment]]\nkind = "arc"\nlength_m = 100.0\nradius_m = 200.0\n', "jumps"),
        ('lanes = 3\n[[segment]]\nkind = "bend"\nlength_m = 100.0\n', "kind"),
        ("lanes = 3\n", "at least one"),
        ('platoon_lane = 5\n[[segment]]\nkind = "straight"\nlength_m = 10.0\n', "platoon_lane"),
        ('[[segment]]\nkind = "clothoid"\nlength_m = 50.0\nto_radius_m = 300.0\n', "end straight"),
    ],
)
def test_a_bad_road_file_names_its_problem(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "road.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=problem):
        read_road(p)


def test_a_road_file_reads(tmp_path: Path) -> None:
    p = tmp_path / "r.toml"
    p.write_text(
        'name = "ring"\nlanes = 2\nplatoon_lane = 0\n'
        '[[segment]]\nkind = "clothoid"\nlength_m = 60.0\nto_radius_m = -300.0\n'
        '[[segment]]\nkind = "arc"\nlength_m = 100.0\nradius_m = -300.0\n'
        '[[segment]]\nkind = "clothoid"\nlength_m = 60.0\n'
    )
    spec = road_spec(p)
    assert spec.name == "ring" and spec.lanes == 2 and len(spec.segment) == 3
    assert road_spec("s-curves") is BUILTIN["s-curves"]
    with pytest.raises(ConfigError, match="no such road"):
        road_spec("nowhere")
