"""The V2V link over Zenoh: BSM publisher, subscribers, liveliness membership, neighbour table.

Keys (DESIGN.md): ``platoon/<p>/veh/<id>/bsm`` carries the signed BSM; the liveliness token
``platoon/<p>/member/<id>`` says a vehicle is present (it disappears within milliseconds when
its process dies and the socket closes, within the lease when it hangs).

Publishers use CongestionControl.DROP (a late BSM is worthless), Priority.REAL_TIME and express
(no batching). Subscriber callbacks check the signature (``Verifier.precheck``: it depends on
the bytes alone) and hand the bytes to the neighbour table's inbox; the agent's loop calls
``poll(now)``, which runs the link's channel and the rest of verification at delivery time, so
message ages are judged when the control loop would see them, and a lockstep run is
deterministic however the callbacks interleave.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable

import zenoh

from platoon.v2v.management import pmm_key
from platoon.v2v.messages import generation_us
from platoon.v2v.neighbours import NeighbourTable, PmmRadio

# Lockstep, the platoon protocol: a non-source's newest BSMs kept aside, per sender (a source
# taken on at a tick needs that tick's, which may have come already).
ASIDE_PER_SENDER = 4


def bsm_key(platoon: str, vehicle_id: int | str) -> str:
    return f"platoon/{platoon}/veh/{vehicle_id}/bsm"


def member_key(platoon: str, vehicle_id: int | str) -> str:
    return f"platoon/{platoon}/member/{vehicle_id}"


def vehicle_of(key: object) -> int | None:
    """The vehicle id in a platoon key, ``.../veh/<id>/<what>`` or ``.../member/<id>`` (a
    platoon name may hold slashes: read from the end); None if it names none."""
    parts = str(key).rsplit("/", 2)
    if len(parts) < 3:
        return None
    text = parts[2] if parts[1] == "member" else parts[1]
    return int(text) if text.isdecimal() else None


class V2VLink:
    """One vehicle's radio. ``clock()`` gives now in seconds (simulated or wall time)."""

    def __init__(
        self,
        session: zenoh.Session,
        platoon: str,
        vehicle_id: int,
        table: NeighbourTable,
        clock: Callable[[], float],
        lockstep: bool = False,
    ) -> None:
        self._session = session
        self._platoon = platoon
        self._table = table
        self._clock = clock
        self._lockstep = lockstep
        self.vehicle_id = vehicle_id
        self.published = 0
        self.received_raw = 0
        # Generation times seen per sender (the last 64), for lockstep pacing.
        self._seen_gen_us: dict[int, deque[int]] = {}
        self._members: set[int] = set()
        self._lock = threading.Lock()
        # Notified when a BSM arrives or membership changes (``wait_seen``).
        self._changed = threading.Condition(self._lock)
        self._publisher = session.declare_publisher(
            bsm_key(platoon, vehicle_id),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._token = session.liveliness().declare_token(member_key(platoon, vehicle_id))
        self._subscribers: list[zenoh.Subscriber[None]] = []
        self._member_sub = session.liveliness().declare_subscriber(
            member_key(platoon, "*"), self._on_member, history=True
        )
        # The platoon protocol's part (``manage``): none until asked.
        self._pmm: PmmRadio | None = None
        self._pmm_pub: zenoh.Publisher | None = None
        self._pmm_sub: zenoh.Subscriber[None] | None = None
        self.pmm_heard: dict[int, int] = {}  # management messages heard, by sender
        self._sources: set[int] = set()
        self._aside: dict[int, deque[tuple[int, bytes]]] = {}
        self._from_us: dict[int, int] = {}  # when each source was taken on (lockstep)

    # -- callbacks: hand off only -------------------------------------------------------
    def _on_member(self, sample: zenoh.Sample) -> None:
        vid = vehicle_of(sample.key_expr)
        if vid is None:
            return
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._members.add(vid)
            else:
                self._members.discard(vid)
            self._changed.notify_all()

    def _on_bsm(self, sender_id: int, sample: zenoh.Sample) -> None:
        self._take(sender_id, sample.payload.to_bytes())

    def _take(self, sender_id: int, raw: bytes) -> None:
        self.received_raw += 1
        arrival = self._clock()
        # Screened and its signature checked here, on arrival, off the control loop's path;
        # what is thrown away never reaches the loop (nor its link's channel).
        env = self._table.screen(sender_id, raw, arrival)
        if env is None:
            return
        gen_us = env.generation_time_us
        with self._changed:
            self._seen_gen_us.setdefault(sender_id, deque(maxlen=64)).append(gen_us)
            self._changed.notify_all()
        t_arrival = None if self._lockstep else arrival
        self._table.inbox.append((sender_id, raw, gen_us * 1e-6, t_arrival))

    # -- the platoon protocol -------------------------------------------------------------
    def manage(self, radio: PmmRadio, everyone: bool) -> None:
        """Take part in the platoon protocol: publish management messages (``publish_pmm``),
        hear every vehicle's into ``radio`` (counted in ``pmm_heard``, for lockstep pacing),
        and follow BSM sources as they change (``follow``). ``everyone`` (lockstep): hear the
        BSMs of every vehicle of the platoon, keep each aside as it arrives (the last few per
        sender) and let the loop ``admit`` the sources' at the start of its cycle: whatever
        the moment a message arrives or a subscription would have been declared, a car hears
        a vehicle's BSMs from the tick it took it on and until the tick it dropped it (the
        in-process backend's routing); in real time the radio subscribes to its sources."""
        self._pmm = radio
        self._pmm_pub = self._session.declare_publisher(
            pmm_key(self._platoon, self.vehicle_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._pmm_sub = self._session.declare_subscriber(pmm_key(self._platoon, "*"), self._on_pmm)
        self._sources = {v for k in self.subscribed_keys if (v := vehicle_of(k)) is not None}
        if everyone:
            for sub in self._subscribers:
                sub.undeclare()  # type: ignore[no-untyped-call]
            self._subscribers = [
                self._session.declare_subscriber(bsm_key(self._platoon, "*"), self._on_any_bsm)
            ]

    def _on_pmm(self, sample: zenoh.Sample) -> None:
        sender = vehicle_of(sample.key_expr)
        if sender is None or sender == self.vehicle_id or self._pmm is None:
            return
        raw = sample.payload.to_bytes()
        arrival = self._clock()
        gen_us = generation_us(raw)
        gen_s = arrival if gen_us is None else gen_us * 1e-6
        with self._changed:
            self._pmm.inbox.append((sender, raw, gen_s, None if self._lockstep else arrival))
            self.pmm_heard[sender] = self.pmm_heard.get(sender, 0) + 1
            self._changed.notify_all()

    def publish_pmm(self, raw: bytes) -> None:
        assert self._pmm_pub is not None
        self._pmm_pub.put(raw)

    def wait_pmm(self, sent: dict[int, int], timeout_s: float) -> bool:
        """Lockstep: sleep until as many management messages of each other vehicle have arrived
        as ``sent`` says it sent (mod 65536, as the frame carries it; one publisher's arrive
        in order); False if ``timeout_s`` passes first."""
        others = {v: n for v, n in sent.items() if v != self.vehicle_id}

        def arrived() -> bool:
            heard = self.pmm_heard
            return all((heard.get(v, 0) - n) & 0xFFFF < 0x8000 for v, n in others.items())

        with self._changed:
            return self._changed.wait_for(arrived, timeout_s)

    def _on_any_bsm(self, sample: zenoh.Sample) -> None:
        sender = vehicle_of(sample.key_expr)
        if sender is None or sender == self.vehicle_id:
            return
        raw = sample.payload.to_bytes()
        gen_us = generation_us(raw)
        if gen_us is None:
            gen_us = -1  # (the screen counts it, as any malformed message)
        with self._changed:
            self._aside.setdefault(sender, deque(maxlen=ASIDE_PER_SENDER)).append((gen_us, raw))
            self._seen_gen_us.setdefault(sender, deque(maxlen=64)).append(gen_us)
            self._changed.notify_all()

    def admit(self, now_us: int) -> None:
        """Lockstep, the platoon protocol, at the start of the cycle at ``now_us``: the BSMs
        kept aside that were generated before it go to the radio if their sender is a source
        (and was when they were made), else are dropped; this very tick's stay aside, since
        who listens to them is decided at its end (``manage``'s docstring)."""
        with self._lock:
            taken: list[tuple[int, bytes]] = []
            for vid, kept in self._aside.items():
                source = vid in self._sources
                since = self._from_us.get(vid, -1)
                while kept and kept[0][0] < now_us:
                    gen, raw = kept.popleft()
                    if source and gen >= since:
                        taken.append((vid, raw))
        for vid, raw in taken:
            self._take(vid, raw)

    def follow(self, sources: Iterable[int], from_us: int) -> None:
        """The BSM sources are now ``sources``, taken on at ``from_us``: in lockstep
        (``manage(everyone=True)``) what ``admit`` lets through; in real time the
        subscriptions."""
        new = set(sources)
        if not self._lockstep:
            keep = []
            for sub in self._subscribers:
                if vehicle_of(sub.key_expr) in new:
                    keep.append(sub)
                else:
                    sub.undeclare()  # type: ignore[no-untyped-call]
            self._subscribers = keep
            old = self._sources
            self._sources = new
            self.listen_to(sorted(new - old))
            return
        with self._lock:
            for vid in new - self._sources:
                self._from_us[vid] = from_us
            self._sources = new

    # -- the loop's side ------------------------------------------------------------------
    def listen_to(self, vehicle_ids: Iterable[int]) -> None:
        for vid in vehicle_ids:
            self._subscribers.append(
                self._session.declare_subscriber(bsm_key(self._platoon, vid), self._handler(vid))
            )

    @property
    def subscribed_keys(self) -> list[str]:
        """The BSM keys this radio listens to (liveliness aside), in the order declared."""
        return [str(sub.key_expr) for sub in self._subscribers]

    def _handler(self, vid: int) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            self._on_bsm(vid, sample)

        return on_sample

    def has_seen(self, sender_id: int, generation_us: int) -> bool:
        """Whether a message with exactly this generation time arrived from ``sender_id``
        (unverified: for lockstep pacing only, never for control)."""
        seen = self._seen_gen_us.get(sender_id)
        return seen is not None and generation_us in seen

    def wait_seen(self, sender_id: int, generation_us: int, timeout_s: float) -> bool:
        """Sleep until ``has_seen(sender_id, generation_us)``; False if ``sender_id`` is not
        (or no longer) a member or ``timeout_s`` passes first (lockstep pacing; the callbacks
        wake it, so a follower waiting for its predecessor costs no CPU meanwhile)."""
        with self._changed:
            self._changed.wait_for(
                lambda: self.has_seen(sender_id, generation_us) or sender_id not in self._members,
                timeout_s,
            )
            return self.has_seen(sender_id, generation_us)

    def publish(self, raw: bytes) -> None:
        self._publisher.put(raw)
        self.published += 1

    def poll(self, now_s: float) -> None:
        self._table.poll(now_s)

    @property
    def table(self) -> NeighbourTable:
        return self._table

    def members(self) -> set[int]:
        with self._lock:
            return set(self._members)

    def neighbour_ages_s(self, now_s: float) -> dict[int, float]:
        return {vid: now_s - got.t_gen_s for vid, got in self._table.newest.items()}

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()  # type: ignore[no-untyped-call]
        self._member_sub.undeclare()  # type: ignore[no-untyped-call]
        for decl in (self._pmm_sub, self._pmm_pub):
            if decl is not None:
                decl.undeclare()  # type: ignore[no-untyped-call]
        self._token.undeclare()  # type: ignore[no-untyped-call]
        self._publisher.undeclare()  # type: ignore[no-untyped-call]

    def __enter__(self) -> V2VLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
