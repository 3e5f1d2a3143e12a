"""The BSM sender's temporary ids, and the neighbour table behind a car's radio (the identity):
what it counts, and the summary of several tables."""

from __future__ import annotations

from platoon.v2v.channel import link_key
from platoon.v2v.neighbours import (
    TEMP_ID_INTERVAL_S,
    BsmSender,
    NeighbourTable,
    summarize_v2v,
)
from platoon.v2v.pki import make_platoon_pki
from platoon.v2v.security import Signer, Verifier

PKI = make_platoon_pki("p1", [1, 2])


def sender(seed: int | None = None, interval_s: float = TEMP_ID_INTERVAL_S) -> BsmSender:
    return BsmSender(Signer(PKI.vehicles[1]), 1, "p1", 1, 4.87, 1.85, seed, interval_s)


def ids(s: BsmSender, times_s: list[float]) -> list[tuple[int, int]]:
    """(temp id, msgCnt) of the BSMs composed at these times."""
    out = []
    for t in times_s:
        b = s.compose(round(t * 1e6), 0.0, 20.0, 0.0, 0.0, "cacc", False)
        out.append((b.temp_id, b.msg_count))
    return out


def test_unseeded_temp_ids_are_random() -> None:
    """Two cars (or one started twice) draw their own: the chance of one id twice among ten is
    1e-8."""
    drawn = {sender().temp_id for _ in range(10)}
    assert len(drawn) == 10


def test_the_temp_id_changes_after_its_interval_and_the_count_with_it() -> None:
    """Ten minutes at 10 Hz with a five-minute id: one id for the first 300 s (msgCnt counting
    up from 0, wrapping), a new one from 300 s on, for the next 300 s, whose count goes on from
    another value (a count that ran on would link the two ids)."""
    s = sender()
    times = [k * 0.1 for k in range(6001)]
    got = ids(s, times)
    first = {tid for (tid, _), t in zip(got, times, strict=True) if t < TEMP_ID_INTERVAL_S}
    second = {
        tid
        for (tid, _), t in zip(got, times, strict=True)
        if TEMP_ID_INTERVAL_S <= t < 2 * TEMP_ID_INTERVAL_S
    }
    assert len(first) == 1 and len(second) == 1 and first != second
    assert len({tid for tid, _ in got}) == 3  # the third from 600 s
    counts = [c for _, c in got]
    assert counts[:3000] == [k % 128 for k in range(3000)]
    assert counts[3001:6000] == [(counts[3000] + k) % 128 for k in range(1, 3000)]


def test_a_seed_fixes_the_ids_and_their_changes() -> None:
    """A simulated run's ids repeat with its seed (the first one as the seed always gave it);
    another seed gives others."""
    times = [0.0, 0.5, 2.0, 3.9, 4.0, 9.0]
    a = ids(sender(seed=42, interval_s=2.0), times)
    assert a == ids(sender(seed=42, interval_s=2.0), times)
    assert len({tid for tid, _ in a}) == 4  # 0, 2.0 (2 s after 0), 4.0, 9.0
    assert a[0] == (link_key(42, 1, 0xB5) & 0xFFFF_FFFF, 0)
    b = ids(sender(seed=43, interval_s=2.0), times)
    assert {tid for tid, _ in a}.isdisjoint({tid for tid, _ in b})


def test_a_car_s_table_counts_what_its_radio_could_not_hear() -> None:
    """Behind the identity radio (a car's), a BSM that never arrived shows as a gap in its
    sender's msgCnt: counted lost, and sent; a new temporary id is not a gap."""
    s = sender(interval_s=1.0)
    table = NeighbourTable(Verifier(PKI.ca.cert, "p1", [PKI.vehicles[1].cert]), 2)
    for k in range(30):  # 3 s at 10 Hz; ids change at 1 s and 2 s
        t = k * 0.1
        raw = s.sign(s.compose(round(t * 1e6), 2.0 * t, 20.0, 0.0, 0.0, "cacc", False))
        if k not in (4, 5, 17):  # three lost on the way
            table.offer(1, raw, t)
        table.poll(t + 0.01)
    assert table.loss_counts() == (30, 3)
    stats = table.stats()
    assert stats.accepted == 27 and stats.latency_ms.n == 27
    v2v = summarize_v2v([stats, stats])
    assert v2v.sent == 60 and v2v.lost == 6 and v2v.received == 54
    assert v2v.latency_ms_p50 == 0.0 and v2v.latency_ms_p99 == 0.0


def test_copies_of_a_forgery_that_came_first_do_not_crowd_out_the_genuine_bsm() -> None:
    """A forgery of the newest BSM (one signature byte flipped) that arrives before the genuine
    one, 20 times, for four BSMs: one signature check each, the copies a lookup, and the genuine
    message after them still has its budget. (Were each copy to spend a check, the budget of 10
    would run out and the genuine BSM be turned away as rate-limited.)"""
    s = sender()
    table = NeighbourTable(Verifier(PKI.ca.cert, "p1", [PKI.vehicles[1].cert]), 2)
    for k in range(5):
        t = 1.0 + k * 0.1
        raw = s.sign(s.compose(round(t * 1e6), 2.0 * t, 20.0, 0.0, 0.0, "cacc", False))
        if k > 0:  # (the first carries the certificate there, and every 0.5 s)
            forged = bytearray(raw)
            forged[-70] ^= 0x01  # inside the signature
            for _ in range(20):
                table.offer(1, bytes(forged), t + 0.001)
        table.offer(1, raw, t + 0.002)
        table.poll(t + 0.01)
    assert table.screened_out == {"bad_signature": 80}
    assert table.verifier.accepted == 5 and table.loss_counts() == (5, 0)
