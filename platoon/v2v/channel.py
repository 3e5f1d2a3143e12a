"""Emulated DSRC channel for one sender -> receiver link, in simulated or wall time.

Broadcast loss is independent per receiver, so every link has its own random stream, seeded
from (seed, sender, receiver): runs repeat exactly.

- latency: base + uniform jitter in [-jitter, +jitter] (floored at zero); delivery order is kept
  (a message is never delivered before the one sent ahead of it) unless ``reorder`` is set;
- loss: Bernoulli with probability ``loss`` when ``burst_len`` <= 1, otherwise a Gilbert-Elliott
  two-state chain (all lost in Bad, none in Good) with P(Bad->Good) = r = 1/burst_len and
  P(Good->Bad) = p = loss r / (1 - loss): stationary loss p/(p + r) = loss, mean burst 1/r
  (facts.md, V2V).
"""

from __future__ import annotations

from collections import deque
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")


class LinkChannel(Generic[T]):
    __slots__ = (
        "_bad",
        "_jitter",
        "_last_due",
        "_latency",
        "_loss",
        "_p_gb",
        "_queue",
        "_r_bg",
        "_reorder",
        "_rng",
        "latencies_s",
        "lost",
        "sent",
    )

    def __init__(
        self,
        latency_s: float = 0.0,
        jitter_s: float = 0.0,
        loss: float = 0.0,
        burst_len: float = 1.0,
        seed: tuple[int, ...] = (0,),
        reorder: bool = False,
    ) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError("loss must be within [0, 1]")
        self._latency = latency_s
        self._jitter = jitter_s
        self._loss = loss
        self._reorder = reorder
        if burst_len > 1.0 and 0.0 < loss < 1.0:
            self._r_bg = 1.0 / burst_len
            self._p_gb = loss * self._r_bg / (1.0 - loss)
        else:
            self._r_bg = 0.0
            self._p_gb = 0.0
        self._bad = False
        self._rng = np.random.default_rng(list(seed))
        self._queue: deque[tuple[float, float, T]] = deque()
        self._last_due = -np.inf
        self.sent = 0
        self.lost = 0
        self.latencies_s: list[float] = []

    def _dropped(self) -> bool:
        if self._loss <= 0.0:
            return False
        if self._loss >= 1.0:
            return True
        u = float(self._rng.random())
        if self._r_bg == 0.0:
            return u < self._loss
        if self._bad:
            self._bad = u >= self._r_bg
        else:
            self._bad = u < self._p_gb
        return self._bad

    def send(self, t_s: float, msg: T) -> None:
        self.sent += 1
        if self._dropped():
            self.lost += 1
            return
        delay = self._latency
        if self._jitter > 0.0:
            delay += float(self._rng.uniform(-self._jitter, self._jitter))
            delay = max(0.0, delay)
        due = t_s + delay
        if not self._reorder and due < self._last_due:
            due = self._last_due
        self._last_due = due
        self._queue.append((due, t_s, msg))
        if self._reorder and len(self._queue) > 1:
            self._queue = deque(sorted(self._queue, key=lambda item: item[0]))

    def deliver(self, t_s: float) -> T | None:
        """Deliver everything due by t_s; return the newest message (or None)."""
        newest: T | None = None
        q = self._queue
        eps = 1e-9  # due times are sums of floats; a message due "now" is delivered now
        while q and q[0][0] <= t_s + eps:
            due, sent_at, msg = q.popleft()
            self.latencies_s.append(due - sent_at)
            newest = msg
        return newest
