"""The platoon protocol among agents (``platoon.agent.membership``), each with its own signer and
verifier under the platoon CA, over emulated radio links (``platoon.v2v.channel.LinkChannel``:
latency, bursty loss), behind cars whose motion is a script: a gap ordered opens at 2 m/s, a
lane change asked for takes 4 s, a new predecessor is matched 1 s after it is named and its
spacing error falls from 5 m at 1 m/s. The physics of the same maneuvers is the world's."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from platoon.agent.membership import MAX_MEMBERS, Facts, ManeuverParams, Membership, Wish
from platoon.v2v.channel import LinkChannel
from platoon.v2v.management import Formation, JoinRequest, Pmm
from platoon.v2v.pki import Pki, make_platoon_pki
from platoon.v2v.security import Signer, Verifier

DT = 0.01
V = 25.0
SPACING = 4.87 + 2.0 + 0.6 * V  # a member's share of the platoon's length at V


@dataclass
class ScriptedCar:
    """The car under a membership: what it would report as the maneuver asks it."""

    m: Membership
    signer: Signer
    verifier: Verifier
    x_m: float
    refuses_gap: bool = False  # never opens the gap it is ordered to (a timeout's cause)
    opened_m: float = 0.0
    lane_t0: float | None = None
    lane_done: bool = False
    pred: int | None = None
    pred_since: float = 0.0
    lead_since: float | None = None

    def facts(self, t: float) -> Facts:
        m = self.m
        self.x_m += V * DT
        order = m.extra_gap_m
        rate = 0.0 if self.refuses_gap else 2.0 * DT
        self.opened_m = (
            min(order, self.opened_m + rate) if order > 0 else max(0.0, self.opened_m - rate)
        )
        if m.lane_change is not None and self.lane_t0 is None:
            self.lane_t0, self.lane_done = t, False
        if self.lane_t0 is not None and t - self.lane_t0 >= 4.0:
            self.lane_done, self.lane_t0 = True, None
        if m.lane_change is None and self.lane_t0 is None:
            self.lane_done = False
        if m.predecessor != self.pred:
            self.pred, self.pred_since = m.predecessor, t
        since = t - self.pred_since
        if m.leads and self.lead_since is None:
            self.lead_since = t
        time_gap = None if self.lead_since is None else 0.6 + 0.2 * (t - self.lead_since)
        return Facts(
            x_m=self.x_m, v_mps=V, extra_gap_m=self.opened_m,
            matched=self.pred is not None and since > 1.0, spacing_error_m=max(0.0, 5.0 - since),
            aligned=True, lane_changed=self.lane_done, time_gap_s=time_gap,
        )  # fmt: skip


class Air:
    """Every car hears every other's management messages through its own emulated link."""

    def __init__(
        self,
        pki: Pki,
        formations: dict[int, Formation | None],
        x: dict[int, float],
        latency_s: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
    ) -> None:
        ca, trusted = pki.ca.cert, [i.cert for i in pki.vehicles.values()]
        self.cars = {
            vid: ScriptedCar(
                Membership(vid, f, seed=seed),
                Signer(pki.vehicles[vid]),
                Verifier(ca, "p1", trusted),
                x[vid],
            )
            for vid, f in formations.items()
        }
        self.links = {
            (a, b): LinkChannel[bytes](latency_s, 0.0, loss, 4.0, (seed, a, b))
            for a in self.cars
            for b in self.cars
            if a != b
        }
        self.t = 0.0
        self.sent: list[tuple[float, int, Pmm]] = []
        self.raw: list[tuple[float, int, bytes]] = []  # ... as signed
        self.k = 0

    def inject(self, receiver: int, sender: int, raw: bytes) -> None:
        """Bytes under ``sender``'s key (an outsider's too) on their way to ``receiver``."""
        link = self.links.setdefault((sender, receiver), LinkChannel[bytes]())
        link.send(self.t, raw)

    def run(self, until_s: float, wishes: dict[float, tuple[int, Wish]] | None = None) -> None:
        wishes = dict(wishes or {})
        while self.t < until_s - 1e-9:
            t = self.t = round(self.k * DT, 9)
            for ts, (vid, w) in list(wishes.items()):
                if ts <= t:
                    self.cars[vid].m.wish(w)
                    del wishes[ts]
            for (_, b), link in self.links.items():
                car = self.cars[b]
                for raw in link.deliver(t):
                    got = car.verifier.accept_pmm(raw, round(t * 1e6))
                    if got is not None:
                        for msg in got[1]:
                            car.m.heard(got[0], msg, t)
            for vid, car in self.cars.items():
                msgs = car.m.step(t, car.facts(t))
                if not msgs:
                    continue
                self.sent.extend((t, vid, msg) for msg in msgs)
                raw = car.signer.sign_pmm(msgs, round(t * 1e6))  # (one bundle a step)
                self.raw.append((t, vid, raw))
                for b in self.cars:
                    if b != vid:
                        self.links[(vid, b)].send(t, raw)
            self.k += 1

    def formation_of(self, vid: int) -> list[int] | None:
        f = self.cars[vid].m.formation
        return None if f is None else list(f.members)

    def events(self, vid: int) -> list[str]:
        return [what for _, what in self.cars[vid].m.events]

    def agree(self, members: list[int]) -> None:
        """Every member holds this formation, version and plan alike; nobody else holds it."""
        held = {vid: c.m.formation for vid, c in self.cars.items()}
        ref = held[members[0]]
        assert ref is not None and ref.members == members and ref.plan is None, ref
        for vid, f in held.items():
            if vid in members:
                assert f == ref, (vid, f, ref)
            else:
                assert f is None or f.platoon != ref.platoon, (vid, f)


@pytest.fixture(scope="module")
def pki() -> Pki:
    return make_platoon_pki("p1", list(range(12)))


def platoon(ids: list[int], pid: int = 0) -> Formation:
    return Formation(pid, 0, ids)


def places(ids: list[int], x0: float = 0.0) -> dict[int, float]:
    return {vid: x0 - i * SPACING for i, vid in enumerate(ids)}


def world(pki: Pki, members: list[int], free: dict[int, float], **kw: object) -> Air:
    forms: dict[int, Formation | None] = dict.fromkeys(members, platoon(members))
    forms.update(dict.fromkeys(free))
    return Air(pki, forms, places(members) | free, **kw)  # type: ignore[arg-type]


def done_times(air: Air, leader: int) -> list[float]:
    return [t for t, what in air.cars[leader].m.events if what.endswith(" done")]


def test_join_at_the_tail(pki: Pki) -> None:
    """A car behind asks; the leader puts it last at once; it closes up and is done."""
    air = world(pki, [0, 1, 2], {5: -4 * SPACING})
    air.run(10.0, {1.0: (5, Wish("join"))})
    air.agree([0, 1, 2, 5])
    assert air.cars[5].m.predecessor == 2
    (t_done,) = done_times(air, 0)
    assert 1.0 + 4.0 < t_done < 1.0 + 4.3, t_done
    assert "join " in " ".join(air.events(5)) and air.cars[5].m.refused == {}


def test_join_at_the_front_makes_the_joiner_leader(pki: Pki) -> None:
    air = world(pki, [0, 1, 2], {7: 30.0})
    air.run(15.0, {1.0: (7, Wish("join", "front"))})
    air.agree([7, 0, 1, 2])
    assert air.cars[7].m.leads and air.cars[0].m.predecessor == 7
    assert "leads platoon 0" in air.events(7)


def test_leave_from_the_middle(pki: Pki) -> None:
    air = world(pki, [0, 1, 2, 3], {})
    air.run(12.0, {1.0: (2, Wish("leave"))})
    air.agree([0, 1, 3])
    assert air.cars[2].m.formation is None and air.cars[3].m.predecessor == 1
    assert air.cars[2].m.lane_change is None  # out of the lane: done asking
    (t_done,) = done_times(air, 0)
    assert 1.0 + 4.0 < t_done < 1.0 + 4.3, t_done  # the car behind closes up


def test_the_leader_leaves_and_hands_over(pki: Pki) -> None:
    air = world(pki, [0, 1, 2, 3], {})
    air.run(12.0, {1.0: (0, Wish("leave"))})
    air.agree([1, 2, 3])
    assert air.cars[0].m.formation is None and air.cars[1].m.leads
    (t_done,) = done_times(air, 1)  # the new leader finishes it: the leaver is out of the lane
    assert 1.0 + 4.0 < t_done < 1.0 + 4.3, t_done
    # After the handover the new leader's word counts, the old one's no longer.
    f = air.cars[1].m.formation
    assert f is not None
    forged = Formation(f.platoon, f.version + 1, [0, 1, 2, 3])
    air.inject(2, 0, air.cars[0].signer.sign_pmm([forged], round(air.t * 1e6)))
    air.run(13.0)
    air.agree([1, 2, 3])
    assert air.cars[2].m.refused["not from the leader"] == 1


def test_split_and_merge_again(pki: Pki) -> None:
    air = world(pki, [0, 1, 2, 3, 4, 5], {})
    air.run(12.0, {1.0: (3, Wish("split"))})
    air.agree([0, 1, 2])
    air.agree([3, 4, 5])
    assert air.cars[3].m.leads and air.cars[3].m.formation.platoon == 3  # type: ignore[union-attr]
    (t_split,) = done_times(air, 0)
    assert 1.0 + 6.5 < t_split < 1.0 + 6.8, t_split  # the new leader's time gap: 0.6 -> 1.9 s
    air.run(30.0, {13.0: (3, Wish("merge"))})
    air.agree([0, 1, 2, 3, 4, 5])
    assert [air.cars[v].m.predecessor for v in range(6)] == [None, 0, 1, 2, 3, 4]
    merged = air.cars[4].m.known[3]
    assert merged.successor == 0  # the rear platoon's last word


def test_one_maneuver_at_a_time_and_the_limits(pki: Pki) -> None:
    """A second request while one is under way is rejected as busy; a full platoon, a joiner
    too slow or too far, a place that is not there: each rejected for its reason, and nothing
    changes."""
    air = world(pki, [0, 1, 2], {8: -3 * SPACING, 9: -1.5 * SPACING})
    air.run(3.0, {1.0: (9, Wish("join", "before", 2)), 1.5: (8, Wish("join"))})
    assert "join " in air.events(0)[0] and "rejected: busy" in " ".join(air.events(8))
    air.run(40.0)
    air.agree([0, 1, 9, 2])
    full = list(range(MAX_MEMBERS))
    air = world(pki, full, {10: -MAX_MEMBERS * SPACING, 11: -500.0 * SPACING})
    air.run(3.0, {1.0: (10, Wish("join")), 2.0: (11, Wish("join", "before", 4))})
    assert "rejected: full" in " ".join(air.events(10))
    assert "rejected: full" in " ".join(air.events(11))
    air = world(pki, [0, 1, 2], {10: -3 * SPACING, 11: -600.0})
    air.run(4.0, {1.0: (10, Wish("join", "before", 7)), 2.0: (11, Wish("join"))})
    assert "rejected: position" in " ".join(air.events(10))
    assert "rejected: position" in " ".join(air.events(11))
    air.agree([0, 1, 2])


def test_a_phase_that_times_out_is_aborted_and_everything_returns(pki: Pki) -> None:
    """The opener never opens: at the open-gap timeout (20 s) the leader aborts with the
    reason; the formation is the one before, the joiner is told, the opener holds no gap."""
    air = world(pki, [0, 1, 2], {9: -1.5 * SPACING})
    air.cars[2].refuses_gap = True
    air.run(25.0, {1.0: (9, Wish("join", "before", 2))})
    air.agree([0, 1, 2])
    assert any("aborted: timeout in open-gap" in e for e in air.events(0))
    assert any("aborted by 0: timeout in open-gap" in e for e in air.events(9))
    assert air.cars[2].m.extra_gap_m == 0.0 and air.cars[9].m.plan is None


def test_forgeries_and_replays_change_nothing(pki: Pki) -> None:
    """A join request signed under another CA, a formation signed by a follower, and an old
    formation's bytes sent again: each rejected and counted, and nothing changes."""
    air = world(pki, [0, 1, 2], {})
    air.run(2.0)
    outsider = make_platoon_pki("p1", [9])
    req = JoinRequest(1, 9, 0, "tail", None, -3 * SPACING, V, 4.87)
    air.inject(0, 9, Signer(outsider.vehicles[9]).sign_pmm([req], round(air.t * 1e6)))
    by_follower = Formation(0, 99, [1, 0, 2])
    air.inject(2, 1, air.cars[1].signer.sign_pmm([by_follower], round(air.t * 1e6)))
    old = next(raw for t, vid, raw in air.raw if vid == 0 and t >= 1.5)  # 0.5 s old
    air.inject(1, 0, old)
    air.run(4.0)
    air.agree([0, 1, 2])
    assert air.cars[0].verifier.rejected["bad_certificate"] == 1
    assert air.cars[2].m.refused["not from the leader"] == 1
    assert (
        air.cars[1].verifier.rejected["stale"] == 1 or air.cars[1].verifier.rejected["replay"] == 1
    )
    assert [e for e in air.events(0) if "join" in e] == []


def test_join_in_the_middle_goes_through_its_phases(pki: Pki) -> None:
    """The opener opens the joiner's length plus the policy gap (4.87 + 2 + 0.6 x 25 = 21.87 m,
    open to 1 m at 2 m/s: 10.4 s), the joiner changes lane (4 s), the opener closes up (to
    1 m of spacing error: 4 s); each message a step (10 ms) on the air."""
    air = world(pki, [0, 1, 2, 3], {9: -1.5 * SPACING})
    air.run(40.0, {1.0: (9, Wish("join", "before", 2))})
    air.agree([0, 1, 9, 2, 3])
    phases = [
        m.plan.phase for _, v, m in air.sent if v == 0 and isinstance(m, Formation) and m.plan
    ]
    order = list(dict.fromkeys(phases))
    assert order == ["open-gap", "change-lane", "close-up"], order
    plan = next(m.plan for _, _, m in air.sent if isinstance(m, Formation) and m.plan)
    assert plan.opener == 2 and plan.gap_m == pytest.approx(21.87)
    (t_done,) = done_times(air, 0)
    assert 1.0 + 10.44 + 4.0 + 4.0 < t_done < 1.0 + 10.44 + 4.0 + 4.0 + 0.3, t_done


# (members, free cars and where, the wish, who asks, the formations at the end)
MANEUVERS = {
    "join-tail": ([0, 1, 2, 3], {9: -5 * SPACING}, Wish("join"), 9, [[0, 1, 2, 3, 9]]),
    "join-middle": (
        [0, 1, 2, 3],
        {9: -1.5 * SPACING},
        Wish("join", "before", 2),
        9,
        [[0, 1, 9, 2, 3]],
    ),
    "join-front": ([0, 1, 2, 3], {9: 30.0}, Wish("join", "front"), 9, [[9, 0, 1, 2, 3]]),
    "leave-middle": ([0, 1, 2, 3], {}, Wish("leave"), 2, [[0, 1, 3]]),
    "leave-leader": ([0, 1, 2, 3], {}, Wish("leave"), 0, [[1, 2, 3]]),
    "split": ([0, 1, 2, 3], {}, Wish("split"), 2, [[0, 1], [2, 3]]),
}


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("name", MANEUVERS)
def test_under_loss_every_maneuver_ends_and_the_cars_agree(pki: Pki, name: str, seed: int) -> None:
    """100 ms latency and 30 % bursty loss (bursts of 4 slots) on every link, five seeds: the
    maneuver is done (or aborted with a reason) within its phases' timeouts, and every car
    holds the same formation as the others of its platoon."""
    members, free, wish, who, final = MANEUVERS[name]
    air = world(pki, members, free, latency_s=0.1, loss=0.3, seed=seed)
    air.run(60.0, {1.0: (who, wish)})
    ends = [
        (t, what) for vid in air.cars for t, what in air.cars[vid].m.events
        if what.endswith(" done") or " aborted" in what
    ]  # fmt: skip
    assert ends, air.events(0)
    prm = ManeuverParams()
    budget = prm.answer_s + prm.open_gap_s + prm.change_lane_s + prm.close_up_s
    assert ends[0][0] - 1.0 < budget, ends
    for f in final:
        air.agree(f)
    assert all(c.m.lane_change is None for c in air.cars.values())


def test_under_loss_a_merge_ends_and_the_cars_agree(pki: Pki) -> None:
    """Two platoons of four, the rear one asking; the same loss, five seeds."""
    for seed in range(5):
        forms: dict[int, Formation | None] = dict.fromkeys([0, 1, 2, 3], platoon([0, 1, 2, 3]))
        forms.update(dict.fromkeys([4, 5, 6, 7], platoon([4, 5, 6, 7], 4)))
        x = places([0, 1, 2, 3]) | places([4, 5, 6, 7], -4 * SPACING - 100.0)
        air = Air(pki, forms, x, latency_s=0.1, loss=0.3, seed=seed)
        air.run(40.0, {1.0: (4, Wish("merge"))})
        air.agree([0, 1, 2, 3, 4, 5, 6, 7])


def test_a_member_that_cannot_go_on_gives_up_and_the_leader_aborts(pki: Pki) -> None:
    """The opener's driver takes over while it opens the gap: it gives up, the leader aborts
    with its reason, and the formation is the one before."""
    air = world(pki, [0, 1, 2], {9: -1.5 * SPACING})
    air.run(5.0, {1.0: (9, Wish("join", "before", 2))})
    assert air.cars[2].m.extra_gap_m > 0.0
    air.cars[2].m.give_up("the driver took over", air.t)
    air.run(6.0)
    air.agree([0, 1, 2])
    assert any("aborted: the driver took over (vehicle 2)" in e for e in air.events(0))
    assert air.cars[2].m.extra_gap_m == 0.0 and air.cars[9].m.plan is None
