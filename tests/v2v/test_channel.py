"""Channel emulation: latency, order, Bernoulli and Gilbert-Elliott loss, seeded streams."""

import numpy as np
import pytest

from platoon.v2v.channel import LinkChannel


def test_latency_without_jitter_is_exact() -> None:
    ch: LinkChannel[int] = LinkChannel(latency_s=0.1, seed=(1, 0, 1))
    got = []
    for k in range(2000):
        t = k * 0.01
        if k % 10 == 0:
            ch.send(t, k)
        m = ch.deliver(t)
        if m is not None:
            got.append((t, m))
    lat = np.asarray(ch.latencies_s)
    assert np.allclose(lat, 0.1)
    assert all(abs(t - m * 0.01 - 0.1) < 1e-9 for t, m in got)


def test_jitter_keeps_order_by_default() -> None:
    ch: LinkChannel[int] = LinkChannel(latency_s=0.05, jitter_s=0.04, seed=(3, 0, 1))
    seen = []
    for k in range(5000):
        ch.send(k * 0.01, k)
        m = ch.deliver(k * 0.01)
        if m is not None:
            seen.append(m)
    assert seen == sorted(seen)
    lat = np.asarray(ch.latencies_s)
    assert lat.min() >= 0.01 - 1e-12 and lat.max() <= 0.09 + 0.04


def test_gilbert_elliott_loss_ratio_and_burst_length() -> None:
    ch: LinkChannel[int] = LinkChannel(loss=0.2, burst_len=4.0, seed=(7, 2, 3))
    lost = []
    for k in range(20_000):
        before = ch.lost
        ch.send(k * 0.1, k)
        lost.append(ch.lost > before)
    x = np.asarray(lost)
    assert x.mean() == pytest.approx(0.2, abs=0.02)
    # Mean length of runs of consecutive losses.
    edges = np.diff(np.concatenate([[0], x.astype(int), [0]]))
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert runs.mean() == pytest.approx(4.0, abs=0.5)


def test_bernoulli_loss_and_repeatable_streams() -> None:
    def pattern(seed: tuple[int, ...]) -> list[bool]:
        ch: LinkChannel[int] = LinkChannel(loss=0.3, seed=seed)
        out = []
        for k in range(10_000):
            n = ch.lost
            ch.send(float(k), k)
            out.append(ch.lost > n)
        return out

    a, b, c = pattern((5, 0, 1)), pattern((5, 0, 1)), pattern((5, 1, 2))
    assert a == b and a != c
    assert np.mean(a) == pytest.approx(0.3, abs=0.02)


def test_total_loss() -> None:
    ch: LinkChannel[int] = LinkChannel(loss=1.0, burst_len=3.0)
    for k in range(100):
        ch.send(float(k), k)
    assert ch.lost == 100 and ch.deliver(1e9) is None
