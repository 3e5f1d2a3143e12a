"""The radio in front of a receiver, per sender -> receiver link: emulated, or the identity.

A receiver's neighbour table (``platoon.v2v.neighbours``) hands every message it receives to a
``Channel`` of the link and takes from it what is due. What channel the table gets is the
configuration's business (``platoon.agent.core.build_agent_core``): a simulated run that asks
for latency, jitter, loss, blackouts or a range gets the emulation (``LinkChannel``); a car, or
a run that asks for none, gets ``IdentityChannel``, which delivers at the next poll whatever
arrived, draws no random numbers and keeps nothing but the messages between two polls.

The emulated DSRC channel works in simulated or wall time. Broadcast loss is independent per
receiver, so every link draws from its own random stream, keyed on (seed, sender, receiver).
It is a property of time, not of traffic: its state is drawn per BSM slot (slot = round(t_send
x bsm_hz)), with a counter-based generator (SplitMix64 of seed, link and slot), so runs repeat
exactly and a message injected by an outsider neither consumes the link's random numbers nor
changes what happens to genuine ones.

- latency: base + uniform jitter in [-jitter, +jitter] (floored at zero); delivery order follows
  generation order (a message is never delivered before one generated earlier) unless
  ``reorder`` is set;
- loss: Bernoulli with probability ``loss`` when ``burst_len`` <= 1; otherwise a Gilbert-Elliott
  two-state chain over slots (all lost in Bad, none in Good) with P(Bad->Good) = r = 1/burst_len
  and P(Good->Bad) = p = loss r / (1 - loss): stationary loss p/(p + r) = loss, mean burst 1/r
  (facts.md, V2V);
- blackouts: every message generated inside one of the windows is lost;
- optionally a delivery ratio that falls with distance: PDR(d) = 1 / (1 + (d / range_m)^4)
  on top of the above (a logistic-like fall-off; half the messages get through at ``range_m``).
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sized
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

from platoon.histogram import MsHistogram

T = TypeVar("T")

_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def uniform(key: int, slot: int, stream: int) -> float:
    """A uniform in [0, 1) that depends only on (key, slot, stream)."""
    x = _splitmix64(key ^ _splitmix64((slot << 4) ^ stream))
    return (x >> 11) * (1.0 / (1 << 53))


def link_key(seed: int, sender: int, receiver: int) -> int:
    return _splitmix64(_splitmix64(_splitmix64(seed & _MASK) ^ sender) ^ (receiver << 20))


@dataclass(frozen=True)
class ChannelParams:
    """The emulated radio's settings (module docstring); all zero: nothing to emulate."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    burst_len: float = 1.0
    bsm_hz: float = 10.0
    range_m: float | None = None
    blackouts: tuple[tuple[float, float], ...] = ()

    @property
    def emulates(self) -> bool:
        """Whether these settings change anything a radio does (a burst length without loss
        and the slot rate alone do not)."""
        return (
            self.latency_s > 0.0
            or self.jitter_s > 0.0
            or self.loss > 0.0
            or self.range_m is not None
            or bool(self.blackouts)
        )


# J2735's DE_MsgCount: a sender may restart its count after this long without sending, so a
# gap in the count across a longer silence says nothing of what was lost.
MSG_COUNT_RESTART_S = 10.0


class Channel(Protocol[T]):
    """One sender -> receiver link as its receiver's table uses it."""

    @property
    def in_flight(self) -> Sized:
        """The messages sent and not yet delivered."""
        ...

    @property
    def sent(self) -> int:
        """Messages the sender sent on this link, as far as the receiver can know."""
        ...

    @property
    def lost(self) -> int: ...

    @property
    def latency_ms(self) -> MsHistogram:
        """Every delivered message's latency (ms: from its generation to its delivery)."""
        ...

    def send(
        self,
        t_send_s: float,
        msg: T,
        distance_m: float | None = None,
        t_arrival_s: float | None = None,
    ) -> None: ...

    def deliver(self, t_s: float) -> list[T]: ...

    def heard(self, temp_id: int, msg_count: int, t_gen_s: float) -> None:
        """A delivered message's sender ids, told when it became the sender's newest."""
        ...


class IdentityChannel(Generic[T]):
    """The radio of a car: what arrived is delivered at the next poll, in arrival order, with
    the latency its arrival time says (zero without one: lockstep). A message is never heard at
    the instant it was generated (as ``LinkChannel`` with zero latency: a control step cannot
    use its own step's broadcast). Nothing is drawn at random.

    ``lost`` counts the gaps in the senders' msgCount (J2735 DE_MsgCount: a non-sequential
    number says messages were lost): between two messages of the same temporary id, less than
    ``MSG_COUNT_RESTART_S`` apart; ``sent`` counts what arrived and what the gaps say was lost.
    (Fewer than 128 lost in a row: beyond that the count wraps, and the sender is stale anyway.)
    """

    __slots__ = ("_count", "_t_gen_s", "_temp_id", "in_flight", "latency_ms", "lost", "sent")

    def __init__(self) -> None:
        # (generation s, arrival s or None, message), in arrival order
        self.in_flight: list[tuple[float, float | None, T]] = []
        self.sent = 0
        self.lost = 0
        self.latency_ms = MsHistogram()
        self._temp_id: int | None = None
        self._count = 0
        self._t_gen_s = 0.0

    def send(
        self,
        t_send_s: float,
        msg: T,
        distance_m: float | None = None,
        t_arrival_s: float | None = None,
    ) -> None:
        """A message generated at t_send_s arrived (at t_arrival_s if known: wall time)."""
        self.sent += 1
        self.in_flight.append((t_send_s, t_arrival_s, msg))

    def deliver(self, t_s: float) -> list[T]:
        """Everything that arrived, except what was generated at t_s itself or later."""
        q = self.in_flight
        if not q:
            return []
        eps = 1e-9  # (as LinkChannel's)
        n = 0
        while n < len(q) and q[n][0] < t_s - eps:
            n += 1
        if n == 0:
            return []
        out = []
        add = self.latency_ms.add
        for t_gen, t_arr, msg in q[:n]:
            add(0.0 if t_arr is None or t_arr < t_gen else (t_arr - t_gen) * 1000.0)
            out.append(msg)
        del q[:n]
        return out

    def heard(self, temp_id: int, msg_count: int, t_gen_s: float) -> None:
        if temp_id == self._temp_id and t_gen_s - self._t_gen_s < MSG_COUNT_RESTART_S:
            gap = (msg_count - self._count - 1) & 0x7F
            self.lost += gap
            self.sent += gap
        self._temp_id, self._count, self._t_gen_s = temp_id, msg_count, t_gen_s


ChannelFactory = Callable[[int, int], Channel[bytes]]
"""The channel of a (sender, receiver) link: what a neighbour table is given."""


def identity_channels(sender_id: int, receiver_id: int) -> Channel[bytes]:
    return IdentityChannel()


def emulated_channels(params: ChannelParams, seed: int) -> ChannelFactory:
    """``LinkChannel``s with ``params``, each link's random stream keyed on (seed, sender,
    receiver)."""

    def make(sender_id: int, receiver_id: int) -> Channel[bytes]:
        p = params
        return LinkChannel(
            latency_s=p.latency_s, jitter_s=p.jitter_s, loss=p.loss, burst_len=p.burst_len,
            seed=(seed, sender_id, receiver_id), bsm_hz=p.bsm_hz, range_m=p.range_m,
            blackouts=p.blackouts,
        )  # fmt: skip

    return make


class LinkChannel(Generic[T]):
    __slots__ = (
        "_bad",
        "_blackouts",
        "_jitter",
        "_key",
        "_last_due",
        "_last_send",
        "_latency",
        "_loss",
        "_p_gb",
        "_r_bg",
        "_range",
        "_reorder",
        "_seq",
        "_slot",
        "_slot_hz",
        "in_flight",
        "latency_ms",
        "lost",
        "sent",
    )

    def __init__(
        self,
        latency_s: float = 0.0,
        jitter_s: float = 0.0,
        loss: float = 0.0,
        burst_len: float = 1.0,
        seed: tuple[int, int, int] = (0, 0, 1),
        bsm_hz: float = 10.0,
        reorder: bool = False,
        range_m: float | None = None,
        blackouts: tuple[tuple[float, float], ...] = (),
    ) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError("loss must be within [0, 1]")
        self._latency = latency_s
        self._jitter = jitter_s
        self._loss = loss
        self._reorder = reorder
        self._range = range_m
        self._blackouts = blackouts
        self._slot_hz = bsm_hz
        if burst_len > 1.0 and 0.0 < loss < 1.0:
            self._r_bg = 1.0 / burst_len
            self._p_gb = loss * self._r_bg / (1.0 - loss)
        else:
            self._r_bg = 0.0
            self._p_gb = 0.0
        self._key = link_key(*seed)
        self._bad = False
        self._slot: int | None = None  # last slot the Gilbert-Elliott chain was advanced to
        # Messages sent and not yet delivered, in delivery order: (due, seq, sent, message).
        self.in_flight: list[tuple[float, int, float, T]] = []
        self._seq = 0
        self._last_send = float("-inf")
        self._last_due = float("-inf")
        self.sent = 0
        self.lost = 0
        # Every delivered message's latency, bounded however long the run (a lockstep run's
        # are discrete: their percentiles exact, platoon.histogram).
        self.latency_ms = MsHistogram()

    def _state_bad(self, slot: int) -> bool:
        """Gilbert-Elliott state at ``slot``, advancing the chain slot by slot (forward only;
        an older slot is looked up from the current state, which is what a receiver sees)."""
        if self._slot is None:
            # Start from the stationary distribution.
            self._bad = uniform(self._key, slot, 1) < self._loss
            self._slot = slot
        while self._slot < slot:
            self._slot += 1
            u = uniform(self._key, self._slot, 1)
            self._bad = (u >= self._r_bg) if self._bad else (u < self._p_gb)
        return self._bad

    def _dropped(self, slot: int, distance_m: float | None) -> bool:
        loss = self._loss
        if loss >= 1.0:
            return True
        if loss > 0.0:
            if self._r_bg == 0.0:
                if uniform(self._key, slot, 2) < loss:
                    return True
            elif self._state_bad(slot):
                return True
        if self._range is not None and distance_m is not None:
            pdr = 1.0 / (1.0 + (distance_m / self._range) ** 4)
            if uniform(self._key, slot, 3) >= pdr:
                return True
        return False

    def send(
        self,
        t_send_s: float,
        msg: T,
        distance_m: float | None = None,
        t_arrival_s: float | None = None,
    ) -> None:
        """Offer a message generated at t_send_s. ``t_arrival_s``: when the real transport
        brought it (wall time); the emulated delivery is never earlier than that."""
        self.sent += 1
        slot = round(t_send_s * self._slot_hz)
        # (a lossless link in range with no blackout, the usual case, skips the calls)
        if (
            (self._loss > 0.0 or (self._range is not None and distance_m is not None))
            and self._dropped(slot, distance_m)
        ) or (self._blackouts and any(a <= t_send_s < b for a, b in self._blackouts)):
            self.lost += 1
            return
        delay = self._latency
        if self._jitter > 0.0:
            delay += self._jitter * (2.0 * uniform(self._key, slot, 4) - 1.0)
            delay = max(0.0, delay)
        due = t_send_s + delay
        if t_arrival_s is not None and t_arrival_s > due:
            due = t_arrival_s
        if not self._reorder and t_send_s >= self._last_send:
            if due < self._last_due:
                due = self._last_due
            self._last_send = t_send_s
            self._last_due = due
        self._seq += 1
        q = self.in_flight
        # In (due, seq) order; seq only grows, so one due no earlier than the last's goes last.
        if not q or q[-1][0] <= due:
            q.append((due, self._seq, t_send_s, msg))
        else:
            bisect.insort(q, (due, self._seq, t_send_s, msg), key=lambda e: (e[0], e[1]))

    def deliver(self, t_s: float) -> list[T]:
        """Everything due by t_s, in delivery order. A message is never heard at the instant it
        was generated (a control step cannot use its own step's broadcast): with zero latency it
        arrives at the next step, in every backend alike."""
        q = self.in_flight
        if not q:
            return []
        eps = 1e-9  # due times are float sums: "now" is now
        n = 0
        while n < len(q) and q[n][0] <= t_s + eps and q[n][2] < t_s - eps:
            n += 1
        if n == 0:
            return []
        out = []
        add = self.latency_ms.add
        for due, _, sent, m in q[:n]:
            # (To the nanosecond: the backends reach the same due and send times by float
            # sums in other orders, 1e-13 ms apart.)
            add(round((due - sent) * 1000.0, 6))
            out.append(m)
        del q[:n]
        return out

    def heard(self, temp_id: int, msg_count: int, t_gen_s: float) -> None:
        """(Nothing: the emulation knows what it lost.)"""
