"""Transport-agnostic V2V endpoints: the BSM sender and the receiver's neighbour table.

The same objects serve the in-process simulator (bytes handed over in memory) and the Zenoh link
(bytes from a subscriber callback), so the in-process run pays the real codec and signature
costs. On the receiving side the order is the radio's: the link's channel first (in a car the
identity; a simulator may emulate latency and loss there, ``platoon.v2v.channel``), then
verification at delivery time, then the newest message per sender is kept.

Before any of it, ``screen`` decides on arrival what may enter the radio at all, cheapest check
first, so that what an outsider throws at a key costs the receiver a bounded amount of work
and never reaches the link's channel (an emulation's loss draws and queues are the genuine
traffic's): too long, not a signed BSM, not newer than the sender's newest verified message (a
copy of a genuine one, however its signature was altered), the very bytes of a message whose
signature failed lately (a forgery that arrived before the genuine message it copies, sent
again and again, costs one check), then a per-sender budget of signature checks
(``SCREEN_RATE_PER_BSM`` times the radio's rate, a token bucket), then the signature itself.
Distinct forgeries faster than the budget can still crowd a genuine message out (bounded work
has that price); they cost the attacker a new message each.
"""

from __future__ import annotations

import secrets
import threading
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass

import msgspec

from platoon.histogram import MsHistogram
from platoon.v2v.channel import Channel, ChannelFactory, identity_channels, link_key
from platoon.v2v.management import Pmm
from platoon.v2v.messages import BSM_VERSION, ENVELOPE_DECODER, Bsm, ControlMode, SignedBsm
from platoon.v2v.security import MAX_AGE_US, MAX_FUTURE_US, REJECT_REASONS, Signer, Verifier
from platoon.vehicle import VehicleClass

# A signed BSM with its certificate is under 500 bytes; anything much longer is not one.
MAX_BSM_BYTES = 2048
# Signature checks allowed per sender: three times its radio's rate, and a second's worth in a
# burst (a vehicle sends bsm_hz a second; a sender over it is not only that vehicle).
SCREEN_RATE_PER_BSM = 3.0
# How long a BSM's temporary id lasts. SAE J2735 (DE_TemporaryID) makes the id random and
# changes it on a timer, at start-up or on other events, so that nobody follows a vehicle by it;
# SAE J2945/1 changes it together with the pseudonym certificate, about every five minutes.
TEMP_ID_INTERVAL_S = 300.0


@dataclass(frozen=True, slots=True)
class Heard:
    """The newest verified BSM from one sender, with its generation time (s)."""

    t_gen_s: float
    bsm: Bsm


class LinkStats(msgspec.Struct, frozen=True):
    """One receiver's radio and verifier counts (``NeighbourTable.stats``): bounded, however
    many messages it heard."""

    sent: int
    lost: int
    latency_ms: MsHistogram
    accepted: int
    rejected: dict[str, int]


class V2vSummary(msgspec.Struct, frozen=True):
    """The run summary's ``v2v`` block, over every receiver: the BSMs the radios sent and
    lost, those verified (``received``) and their share lost; the delivered ones' latency
    percentiles (ms; None: none delivered); those thrown away, in all and by reason (only the
    reasons that happened); the process backend's pacing waits that gave up."""

    sent: int
    received: int
    lost: int
    loss_ratio: float
    latency_ms_p50: float | None
    latency_ms_p99: float | None
    rejected: int
    rejected_by_reason: dict[str, int]
    lockstep_bsm_waits_timed_out: int


class BsmSender:
    """Builds, counts (msgCnt 0..127, wrapping) and signs one vehicle's BSMs.

    The temporary id is random and lasts ``temp_id_interval_s`` (``TEMP_ID_INTERVAL_S``); with
    a new one, msgCnt goes on from a random value too, as J2945/1 asks, since a count that ran
    on would link the new id to the old. (At start-up the count starts at 0: there is no old
    id to link it to.) ``temp_id_seed`` fixes the ids for a repeatable run (the simulator's):
    the n-th id and count are then drawn from a stream keyed on (seed, vehicle), not from the
    operating system's randomness. The signing certificate is the vehicle's platoon identity
    and stays.
    """

    __slots__ = (
        "_count",
        "_drawn",
        "_interval_us",
        "_seed",
        "_signer",
        "_since_us",
        "brake_capability_mps2",
        "length_m",
        "platoon_id",
        "platoon_index",
        "temp_id",
        "vehicle_class",
        "vehicle_id",
        "width_m",
    )

    def __init__(
        self,
        signer: Signer,
        vehicle_id: int,
        platoon_id: str,
        platoon_index: int,
        length_m: float,
        width_m: float,
        temp_id_seed: int | None = None,
        temp_id_interval_s: float = TEMP_ID_INTERVAL_S,
        vehicle_class: VehicleClass = "car",
        brake_capability_mps2: float | None = None,
    ) -> None:
        self._signer = signer
        self.vehicle_class: VehicleClass = vehicle_class
        self.brake_capability_mps2 = brake_capability_mps2
        self.vehicle_id = vehicle_id
        self.platoon_id = platoon_id
        self.platoon_index = platoon_index
        self.length_m = length_m
        self.width_m = width_m
        self._seed = temp_id_seed
        self._drawn = 0
        self._interval_us = round(temp_id_interval_s * 1e6)
        self._since_us: int | None = None  # when the current id was first sent
        self.temp_id, _ = self._draw()
        self._count = 0

    def _draw(self) -> tuple[int, int]:
        """The next (temporary id, msgCnt to go on from)."""
        if self._seed is None:
            bits = secrets.randbits(39)
        else:  # (the first is what the seeded id always was)
            bits = link_key(self._seed, self.vehicle_id, 0xB5 | self._drawn << 8)
        self._drawn += 1
        return bits & 0xFFFF_FFFF, (bits >> 32) & 0x7F

    def compose(
        self,
        t_us: int,
        x_m: float,
        speed_mps: float,
        accel_mps2: float,
        commanded_accel_mps2: float,
        mode: ControlMode,
        brake_applied: bool,
    ) -> Bsm:
        """The next BSM, not yet signed (``sign``): a control loop can act first and sign
        after. A new temporary id once the current one has lasted its interval."""
        since = self._since_us
        if since is None:
            self._since_us = t_us
        elif t_us - since >= self._interval_us:
            self.temp_id, self._count = self._draw()
            self._since_us = t_us
        bsm = Bsm(
            BSM_VERSION, self._count, self.temp_id, self.vehicle_id, t_us, x_m, 0.0,
            max(0.0, speed_mps), 0.0, _clip_accel(accel_mps2), 0.0, brake_applied,
            self.length_m, self.width_m, self.platoon_id, self.platoon_index,
            _clip_accel(commanded_accel_mps2), mode, self.vehicle_class,
            self.brake_capability_mps2,
        )  # fmt: skip
        self._count = (self._count + 1) & 0x7F
        return bsm

    def sign(self, bsm: Bsm) -> bytes:
        return self._signer.sign(bsm)


def _clip_accel(a: float) -> float:
    return 20.0 if a > 20.0 else (-20.0 if a < -20.0 else a)


class NeighbourTable:
    """One receiver's view of the vehicles it listens to: newest verified BSM per sender.
    ``channels`` makes the radio of each sender's link (``platoon.v2v.channel``: the identity
    unless a simulator emulates one); ``bsm_hz``, the senders' rate, sizes the screen's budget.
    """

    def __init__(
        self,
        verifier: Verifier,
        receiver_id: int,
        channels: ChannelFactory = identity_channels,
        bsm_hz: float = 10.0,
    ) -> None:
        self.verifier = verifier
        self.receiver_id = receiver_id
        self._make_channel = channels
        self._bsm_hz = bsm_hz
        self._channels: dict[int, Channel[bytes]] = {}
        self.newest: dict[int, Heard] = {}
        # Bytes handed over by a transport thread: (sender, bytes, generation s, arrival s).
        self.inbox: deque[tuple[int, bytes, float, float | None]] = deque()
        # ``screen``'s state, per sender: the newest verified generation time (us), and the
        # signature-check budget (tokens, time of the last refill).
        self._verified_us: dict[int, int] = {}
        self._budget: dict[int, list[float]] = {}
        self._screen_lock = threading.Lock()
        # (apart from the verifier's counts: this one is written by the transport thread)
        self.screened_out: Counter[str] = Counter()

    def channel(self, sender_id: int) -> Channel[bytes]:
        ch = self._channels.get(sender_id)
        if ch is None:
            ch = self._channels[sender_id] = self._make_channel(sender_id, self.receiver_id)
        return ch

    def screen(self, sender_id: int, raw: bytes, now_s: float) -> SignedBsm | None:
        """Whether bytes that arrived under ``sender_id``'s key at ``now_s`` may enter the radio
        (module docstring): the decoded envelope if so, None (counted) if not. Safe to call
        from a transport thread."""
        with self._screen_lock:
            if len(raw) > MAX_BSM_BYTES:
                return self._out("oversize")
            try:
                env = ENVELOPE_DECODER.decode(raw)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return self._out("malformed")
            if env.generation_time_us <= self._verified_us.get(sender_id, -1):
                return self._out("replay")
            if self.verifier.known_forged(raw):
                return self._out("bad_signature")
            budget = self._budget.get(sender_id)
            hz = self._bsm_hz
            rate = SCREEN_RATE_PER_BSM * hz
            if budget is None:
                budget = self._budget[sender_id] = [hz, now_s]
            budget[0] = min(hz, budget[0] + (now_s - budget[1]) * rate)
            budget[1] = now_s
            if budget[0] < 1.0:
                return self._out("rate_limited")
            budget[0] -= 1.0
            checked = self.verifier.precheck(raw, env)
            if checked is not None:
                signer, ok = checked
                if not ok:
                    return self._out("bad_signature")
                if signer != sender_id:  # a member's genuine message under another's key
                    return self._out("impersonation")
                # Newest only if ``accept`` will take it: one dated outside its window (a
                # stolen key's) must not shadow the genuine messages after it.
                gen, now_us = env.generation_time_us, now_s * 1e6
                if now_us - MAX_AGE_US <= gen <= now_us + MAX_FUTURE_US:
                    self._verified_us[sender_id] = gen
            return env

    def _out(self, reason: str) -> SignedBsm | None:
        self.screened_out[reason] += 1
        return None

    def offer(
        self, sender_id: int, raw: bytes, t_send_s: float, distance_m: float | None = None
    ) -> None:
        """Bytes that arrived under ``sender_id``'s key at ``t_send_s`` (the in-process radio:
        sent and arrived at once): screened, then into the link's channel."""
        if self.screen(sender_id, raw, t_send_s) is not None:
            self.channel(sender_id).send(t_send_s, raw, distance_m)

    def poll(self, now_s: float) -> None:
        """Deliver what the radio has due, verify it, keep the newest per sender."""
        inbox = self.inbox
        if inbox:
            later = []
            while inbox:
                item = inbox.popleft()
                if item[2] >= now_s - 1e-9:
                    # Generated at this very step (a peer ran ahead of us within the tick): it
                    # enters the radio at the next poll, as in the in-process backend.
                    later.append(item)
                    continue
                sender_id, raw, t_send, t_arrival = item
                self.channel(sender_id).send(t_send, raw, None, t_arrival)
            if later:
                inbox.extendleft(reversed(later))
        accept = self.verifier.accept
        for sender_id, ch in self._channels.items():
            if not ch.in_flight:  # (most cycles: nothing on the air; no call)
                continue
            now_us = round(now_s * 1e6)
            for raw in ch.deliver(now_s):
                bsm = accept(raw, now_us)
                if bsm is None:
                    continue
                if bsm.vehicle_id != sender_id:
                    # Signed by a platoon member but sent under another's key: not that sender.
                    self.verifier.rejected["impersonation"] += 1
                    continue
                t_gen = bsm.generation_time_us * 1e-6
                old = self.newest.get(sender_id)
                if old is None or t_gen > old.t_gen_s:
                    self.newest[sender_id] = Heard(t_gen, bsm)
                    ch.heard(bsm.temp_id, bsm.msg_count, t_gen)

    def fresh(self, sender_id: int, now_s: float, stale_after_s: float) -> Heard | None:
        """The newest verified BSM from ``sender_id`` if it is at most ``stale_after_s`` old."""
        got = self.newest.get(sender_id)
        if got is None or now_s - got.t_gen_s > stale_after_s:
            return None
        return got

    def loss_counts(self) -> tuple[int, int]:
        """(sent, lost) by the radio over every sender so far (cheap: for telemetry)."""
        chs = self._channels.values()
        return sum(ch.sent for ch in chs), sum(ch.lost for ch in chs)

    def rejected_counts(self) -> dict[str, int]:
        """What was thrown away, by reason: the verifier's and the screen's together."""
        return dict(self.verifier.rejected + self.screened_out)

    def latency_ms(self) -> MsHistogram:
        """Every delivered message's latency (ms), over this receiver's links."""
        return MsHistogram.merged(ch.latency_ms for ch in self._channels.values())

    def stats(self) -> LinkStats:
        """The counts and the latencies' histogram (an agent's report)."""
        sent, lost = self.loss_counts()
        return LinkStats(
            sent=sent,
            lost=lost,
            latency_ms=self.latency_ms(),
            accepted=self.verifier.accepted,
            rejected=self.rejected_counts(),
        )


def v2v_summary(tables: list[NeighbourTable]) -> V2vSummary:
    """The run summary's ``v2v`` block over all receivers."""
    return summarize_v2v([tb.stats() for tb in tables])


def summarize_v2v(stats: Iterable[LinkStats], lockstep_timeouts: int = 0) -> V2vSummary:
    """The ``v2v`` block from receivers' ``NeighbourTable.stats()`` (in this process, or from
    the agents' reports); their latency histograms merged. ``lockstep_timeouts``: the process
    backend's pacing waits that gave up."""
    sent = lost = accepted = 0
    parts = []
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    for s in stats:
        sent += s.sent
        lost += s.lost
        accepted += s.accepted
        parts.append(s.latency_ms)
        for k, n in s.rejected.items():
            rejected[k] = rejected.get(k, 0) + n
    lat = MsHistogram.merged(parts)
    return V2vSummary(
        sent=sent,
        received=accepted,
        lost=lost,
        loss_ratio=lost / sent if sent else 0.0,
        latency_ms_p50=lat.percentile(50),
        latency_ms_p99=lat.percentile(99),
        rejected=sum(rejected.values()),
        rejected_by_reason={k: n for k, n in rejected.items() if n},
        lockstep_bsm_waits_timed_out=lockstep_timeouts,
    )


# A vehicle repeats a handful of management states (platoon.v2v.management.REPEAT_S): this many
# a second from one sender, a second's worth in a burst, pass the screen; what is beyond is
# not a vehicle's.
PMM_RATE_PER_S = 25.0


class PmmRadio:
    """One receiver's radio for platoon management messages (``platoon.v2v.management``), in
    the order the BSMs' radio has it (module docstring): on arrival a screen (too long; the
    very bytes of a forgery seen lately; beyond ``PMM_RATE_PER_S`` from one sender), then the
    link's channel (the same emulation as the sender's BSMs), then verification at delivery;
    a message signed by another vehicle than the key it came under is an impersonation.
    Every message is delivered, in order (a protocol needs each, not only the newest)."""

    def __init__(
        self, verifier: Verifier, receiver_id: int, channels: ChannelFactory = identity_channels
    ) -> None:
        self.verifier = verifier
        self.receiver_id = receiver_id
        self._make_channel = channels
        self._channels: dict[int, Channel[bytes]] = {}
        self._budget: dict[int, list[float]] = {}
        self.inbox: deque[tuple[int, bytes, float, float | None]] = deque()  # as NeighbourTable's
        self.screened_out: Counter[str] = Counter()

    def offer(
        self, sender_id: int, raw: bytes, t_send_s: float, t_arrival_s: float | None = None
    ) -> None:
        """Bytes that arrived under ``sender_id``'s key, generated at ``t_send_s``."""
        if len(raw) > MAX_BSM_BYTES:
            self.screened_out["oversize"] += 1
            return
        if self.verifier.known_forged(raw):
            self.screened_out["bad_signature"] += 1
            return
        now = t_send_s if t_arrival_s is None else t_arrival_s
        budget = self._budget.get(sender_id)
        if budget is None:
            budget = self._budget[sender_id] = [PMM_RATE_PER_S, now]
        budget[0] = min(PMM_RATE_PER_S, budget[0] + (now - budget[1]) * PMM_RATE_PER_S)
        budget[1] = now
        if budget[0] < 1.0:
            self.screened_out["rate_limited"] += 1
            return
        budget[0] -= 1.0
        ch = self._channels.get(sender_id)
        if ch is None:
            ch = self._channels[sender_id] = self._make_channel(sender_id, self.receiver_id)
        ch.send(t_send_s, raw, None, t_arrival_s)

    def poll(self, now_s: float) -> list[tuple[int, Pmm]]:
        """What the radio has due at ``now_s``, verified: (the signer's vehicle id, message)."""
        inbox = self.inbox
        while inbox:
            self.offer(*inbox.popleft())
        out: list[tuple[int, Pmm]] = []
        now_us = round(now_s * 1e6)
        for sender_id, ch in self._channels.items():
            if not ch.in_flight:
                continue
            for raw in ch.deliver(now_s):
                got = self.verifier.accept_pmm(raw, now_us)
                if got is None:
                    continue
                if got[0] != sender_id:
                    self.verifier.rejected["impersonation"] += 1
                    continue
                out.extend((sender_id, msg) for msg in got[1])
        return out
