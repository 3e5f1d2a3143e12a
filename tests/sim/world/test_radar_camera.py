"""The ESR-like radar and the Mobileye-like camera against geometry worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoon.agent.can_io import TRACK_COASTED, TRACK_NEW, TRACK_NONE, TRACK_UPDATED
from platoon.sim.car.sensors import SensorParams
from platoon.sim.scene.road import Road, RoadSpec, Segment
from platoon.sim.world.camera import CameraParams, LaneCamera
from platoon.sim.world.radar import KIND_CAR, KIND_POST, EsrParams, EsrRadar, Snapshot, uniforms


def snapshot(objs: list[tuple[int, float, float, float, int]]) -> Snapshot:
    """Objects (id, X, Y, vx, kind) on a straight road along X (s = X)."""
    n = len(objs)
    return Snapshot(
        ids=[o[0] for o in objs], s=[o[1] for o in objs], x=[o[1] for o in objs],
        y=[o[2] for o in objs], vx=[o[3] for o in objs], vy=[0.0] * n, ax=[0.0] * n,
        ay=[0.0] * n, half_width=[0.9] * n, kind=[o[4] for o in objs],
    )  # fmt: skip


def exact_radar() -> EsrRadar:
    p = EsrParams(p_detect_car=1.0, p_detect_post=1.0, p_detect_sign=1.0)
    return EsrRadar(p, SensorParams(), seed=0, vehicle=1, noisy=False)


def scan(radar: EsrRadar, snap: Snapshot, n: int = 0, v: float = 20.0) -> dict[int, object]:
    tracks = radar.scan(n, snap, 1, (0.0, 0.0, 0.0), (v, 0.0), (0.0, 0.0), 0.0)
    return {t.slot: t for t in tracks}


def test_polar_measurements_beams_and_occlusion() -> None:
    snap = snapshot([
        (2, 20.0, 0.0, 18.0, KIND_CAR),  # ahead, closing at 2 m/s
        (3, 40.0, 0.2, 18.0, KIND_CAR),  # behind vehicle 2: hidden
        (4, 30.0, -3.5, 25.0, KIND_CAR),  # next lane right: 6.7 deg, long beam
        (5, 100.0, 6.0, 25.0, KIND_CAR),  # two lanes left at 100 m: 3.4 deg, long beam
        (10, 100.0, 3.5, 25.0, KIND_CAR),  # 2.0 deg: within the 2.6 deg vehicle 2 spans
        (6, 30.0, 20.0, 0.0, KIND_POST),  # 33.7 deg at 36 m: only the mid beam (60 m)
        (7, 80.0, 60.0, 0.0, KIND_POST),  # 36.9 deg at 100 m: in neither beam
        (8, 190.0, 0.0, 20.0, KIND_CAR),  # beyond 174 m
        (9, -10.0, 0.0, 20.0, KIND_CAR),  # behind the car
    ])  # fmt: skip
    radar = exact_radar()
    by_slot = scan(radar, snap)
    objs = radar.slot_objects()
    seen = {objs[s]: t for s, t in by_slot.items()}
    assert set(seen) == {2, 4, 5, 6}
    t = seen[4]
    assert t.range_m == pytest.approx(math.hypot(30.0, 3.5))
    assert t.angle_deg == pytest.approx(math.degrees(math.atan2(3.5, 30.0)))  # right: positive
    assert t.range_rate_mps == pytest.approx(5.0 * 30.0 / math.hypot(30.0, 3.5))
    assert seen[2].range_rate_mps == pytest.approx(-2.0) and seen[2].status == TRACK_NEW
    assert seen[6].angle_deg == pytest.approx(-math.degrees(math.atan2(20.0, 30.0)))
    # Slots: nearest first into the lowest free ones.
    assert [objs[s] for s in sorted(by_slot)] == [2, 4, 6, 5]


def test_tracks_keep_their_slot_coast_and_free_it() -> None:
    radar = exact_radar()
    a = snapshot([(2, 20.0, 0.0, 20.0, KIND_CAR), (4, 30.0, -3.5, 20.0, KIND_CAR)])
    first = scan(radar, a, 0)
    assert [t.status for t in first.values()] == [TRACK_NEW, TRACK_NEW]
    again = scan(radar, a, 1)
    assert [t.status for t in again.values()] == [TRACK_UPDATED, TRACK_UPDATED]
    # Object 2 leaves the view: coasted for coast_scans scans, then its slot is freed once.
    b = snapshot([(4, 30.0, -3.5, 20.0, KIND_CAR), (7, 50.0, 0.0, 20.0, KIND_CAR)])
    for n in range(2, 2 + EsrParams().coast_scans):
        got = scan(radar, b, n)
        assert got[0].status == TRACK_COASTED and radar.slot_objects()[0] == 2
    # Object 7 waited for a free slot that is not the one being freed.
    assert radar.slot_objects()[:3] == [2, 4, 7]
    got = scan(radar, b, 9)
    assert got[0].status == TRACK_NONE and radar.slot_objects()[0] is None
    got = scan(radar, b, 10)
    assert 0 not in got and set(radar.slot_objects()[:3]) == {None, 4, 7}


def test_detection_noise_is_a_function_of_its_key() -> None:
    ids = np.arange(50)
    u = uniforms((1, 2, 3), ids, 4)
    assert np.array_equal(u, uniforms((1, 2, 3), ids, 4))
    assert not np.array_equal(u, uniforms((1, 2, 4), ids, 4))
    assert np.array_equal(uniforms((1, 2, 3), ids[10:20], 4), u[:, 10:20])  # per object
    big = uniforms((7,), np.arange(20000), 1)[0]
    assert big.min() > 0.0 and big.max() < 1.0 and abs(big.mean() - 0.5) < 0.01
    noisy = EsrRadar(EsrParams(), SensorParams(), 0, 1, noisy=True)
    snap = snapshot([(2, 20.0, 0.0, 20.0, KIND_CAR)])
    ranges = [scan(noisy, snap, n).get(0) for n in range(400)]
    r = np.asarray([t.range_m for t in ranges if t is not None and t.status != TRACK_COASTED])
    assert r.std() == pytest.approx(SensorParams().radar_range_sigma_mid_m, rel=0.2)


def test_the_camera_fits_the_lane_of_an_arc() -> None:
    R = 250.0
    spec = RoadSpec(
        segment=[
            Segment("straight", 500.0),
            Segment("clothoid", 0.5, to_radius_m=R),  # (nearly) a step into the arc
            Segment("arc", 600.0, radius_m=R),
            Segment("clothoid", 0.5),
        ]
    )
    road = Road(spec, 2000.0)
    cam = LaneCamera(CameraParams(), seed=0, vehicle=1, noisy=False)
    d_lane = spec.lane_center_m(1)
    s_front = 700.0  # on the arc: the camera at 698.1
    _, _, psi = road.pose(s_front, d_lane)
    left, right = cam.frame(0, road, s_front, d_lane, psi, (d_lane + 1.75, d_lane - 1.75),
                            (False, False))  # fmt: skip
    # The car turns round a centre O at its radius Rc = R - d_lane; the camera sits on that
    # circle 1.9 m behind the front bumper, its axes along the car's heading (the tangent at
    # the bumper): in them O = Rc (sin delta, cos delta), delta = 1.9 / Rc. The left boundary
    # is the circle of radius Rc - 1.75 about O, the right one of Rc + 1.75.
    Rc = R - d_lane
    delta = CameraParams().offset_m / Rc
    ox, oy = Rc * math.sin(delta), Rc * math.cos(delta)

    def boundary(x: float, radius: float) -> float:
        return oy - math.sqrt(radius * radius - (x - ox) ** 2)

    for x in (0.0, 10.0, 40.0, 60.0):  # the cubic within 5 cm of the circle over the view
        assert left.y(x) == pytest.approx(boundary(x, Rc - 1.75), abs=0.05)
        assert right.y(x) == pytest.approx(boundary(x, Rc + 1.75), abs=0.05)
    assert left.c1 == pytest.approx(-delta, abs=1e-3)  # the tangent at the camera, seen turned
    assert left.c2 == pytest.approx(1.0 / (2 * (Rc - 1.75)), rel=0.03)  # half the curvature
    assert right.c2 == pytest.approx(1.0 / (2 * (Rc + 1.75)), rel=0.03)
    worn = cam.frame(1, road, s_front, d_lane, psi, (d_lane + 1.75, d_lane - 1.75), (True, False))
    assert worn[0].quality == 0 and worn[0].view_range_m == 0.0 and worn[1].quality == 3


def test_an_oncoming_car_closes_at_both_speeds_and_posts_stand_still() -> None:
    from platoon.sim.scene.traffic import SceneSpec, TrafficSpec
    from platoon.sim.world.surround import Surroundings

    road = RoadSpec(lanes=1, platoon_lane=0, oncoming_lanes=1, post_spacing_m=50.0,
                    sign_spacing_m=0.0, segment=[Segment("straight", 2000.0)])  # fmt: skip
    onc = TrafficSpec(120.0, 0, 20.0, oncoming=True)
    sur = Surroundings(
        SceneSpec(road, [onc]), 2, [4.87] * 2, [1.85] * 2, 10.0, 0, False, SensorParams(), 0.01
    )
    v = 25.0
    by_obj = {}
    for k in (0, 5, 10):  # three scans (a post is seen at 60 % of them), the leader far ahead
        t = k * 0.01
        sur.scan(k, [300.0 + v * t, -30.0 + v * t], [v, v], [0.0, 0.0])
        objs = sur.radars[1].slot_objects()
        by_obj.update({objs[tr.slot]: tr for tr in sur.tracks[1]})
    car = by_obj[1000]
    # 3.5 m to the left, 150 m ahead of the follower's bumper at the first scan (the last one
    # seen: 0.1 s later, 4.5 m nearer): beyond the mid beam's 60 m and in the long beam;
    # closing at 45 m/s along the line of sight.
    ahead = 150.0 - 45.0 * 0.1
    assert car.range_m == pytest.approx(math.hypot(ahead, 3.5), abs=0.05)
    assert car.range_rate_mps == pytest.approx(-45.0 * ahead / math.hypot(ahead, 3.5), abs=0.05)
    posts = [tr for o, tr in by_obj.items() if o is not None and o >= 100_000]
    assert posts and all(
        tr.range_rate_mps == pytest.approx(-v * math.cos(math.radians(tr.angle_deg)), abs=1e-6)
        for tr in posts
    )
    # The leader (330 m ahead: beyond the radar) is nobody's truth; the oncoming car never is.
    assert sur.followers[1].truth is None
