"""Attackers for the hardening tests: a Zenoh client on a run's network that writes garbage
into one car's CAN bus (the simulator's transport), or floods the radio with forged BSMs under
one vehicle's key. Each runs in a thread for a window of wall time and counts what it sent."""

from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass, field

import zenoh

from platoon.agent import can_io
from platoon.sim.backends.can_transport import can_key, encode_batch
from platoon.v2v.link import bsm_key
from platoon.v2v.zenoh_io import ZenohOptions, open_session


@dataclass
class Attack:
    """A thread that attacks from ``start_s`` to ``start_s + length_s`` after the run's agents
    are seen (their first BSM), as a Zenoh client of ``endpoint``."""

    endpoint: str
    platoon: str = "p1"
    start_s: float = 2.0
    length_s: float = 15.0
    sent: int = 0
    began: float | None = None
    ended: float | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None

    def begin(self) -> Attack:
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        return self

    def end(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=30)

    def _run(self) -> None:
        with open_session(ZenohOptions(connect=[self.endpoint])) as s:
            seen = threading.Event()
            newest: list[bytes] = []

            def on_bsm(sample: zenoh.Sample) -> None:
                newest[:] = [sample.payload.to_bytes()]
                seen.set()

            s.declare_subscriber(
                bsm_key(self.platoon, 1), on_bsm, allowed_origin=zenoh.Locality.REMOTE
            )
            while not seen.wait(0.05):
                if self.stop.is_set():
                    return
            if self.stop.wait(self.start_s):
                return
            self.began = time.monotonic()
            end = self.began + self.length_s
            while time.monotonic() < end and not self.stop.is_set():
                self.step(s, newest)
            self.ended = time.monotonic()

    @property
    def attacked_s(self) -> float:
        """How long it attacked (0 if it never began)."""
        return 0.0 if self.began is None or self.ended is None else self.ended - self.began

    def step(self, session: zenoh.Session, newest: list[bytes]) -> None:
        raise NotImplementedError

    @property
    def rate_per_s(self) -> float:
        raise NotImplementedError


# Every id the DBC defines but the simulator's clock (which only the world sends).
GARBAGE_IDS = [m.frame_id for m in can_io.layout().messages if m.frame_id != can_io.SIM_CLOCK]


@dataclass
class CanGarbage(Attack):
    """Random frames with the DBC's ids, random lengths (0-8) and contents, ``hz`` a second,
    into vehicle ``vehicle``'s bus (what the car's agent reads)."""

    vehicle: int = 3
    hz: float = 100.0
    seed: int = 0

    @property
    def rate_per_s(self) -> float:
        return self.hz

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def step(self, session: zenoh.Session, newest: list[bytes]) -> None:
        rng = self._rng
        fid = rng.choice(GARBAGE_IDS)
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
        session.put(can_key(self.platoon, self.vehicle, "rx"), encode_batch(0.0, [(fid, data)]))
        self.sent += 1
        # Absolute deadlines (began + sent / hz): a late wake-up on a loaded machine is made up
        # by the next frames, not lost.
        assert self.began is not None
        delay = self.began + self.sent / self.hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)


@dataclass
class BsmFlood(Attack):
    """``rate`` forged BSMs a second under vehicle 1's key: a copy of its newest genuine BSM
    with one signature byte flipped (sent in bursts of ``burst`` every burst/rate s)."""

    rate: float = 2000.0
    burst: int = 20

    @property
    def rate_per_s(self) -> float:
        return self.rate

    def step(self, session: zenoh.Session, newest: list[bytes]) -> None:
        t0 = time.monotonic()
        if newest:
            forged = bytearray(newest[0])
            forged[-70] ^= 0x01  # inside the signature
            raw = bytes(forged)
            key = bsm_key(self.platoon, 1)
            for _ in range(self.burst):
                session.put(key, raw)
            self.sent += self.burst
        delay = self.burst / self.rate - (time.monotonic() - t0)
        if delay > 0:
            time.sleep(delay)
