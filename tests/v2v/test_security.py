"""Signing and verification: every rejection reason, fuzzing, and attacks in a running platoon."""

from __future__ import annotations

import contextlib
import random
from pathlib import Path

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.v2v.messages import BSM_VERSION, ENVELOPE_DECODER, SignedBsm, encode
from platoon.v2v.neighbours import BsmSender
from platoon.v2v.pki import (
    Pki,
    hashed_id8,
    load_ca,
    load_identity,
    make_platoon_pki,
    vehicle_id_of,
    write_pki,
)
from platoon.v2v.security import CHECKED_MAX, Signer, Verifier
from tests.conftest import sim_config
from tests.v2v.test_messages import bsm


@pytest.fixture(scope="module")
def pki() -> Pki:
    return make_platoon_pki("p1", [1, 2, 3])


@pytest.fixture(scope="module")
def other_pki() -> Pki:
    return make_platoon_pki("p1", [1, 2, 3])  # same names, another CA


def verifier(pki: Pki, trusted: bool = True) -> Verifier:
    certs = [i.cert for i in pki.vehicles.values()] if trusted else []
    return Verifier(pki.ca.cert, "p1", certs)


T0 = 10_000_000


def test_valid_message_is_accepted_and_size(pki: Pki) -> None:
    s = Signer(pki.vehicles[2])
    first = s.sign(bsm(generation_time_us=T0))
    second = s.sign(bsm(generation_time_us=T0 + 100_000))
    v = verifier(pki)
    assert v.accept(first, T0) == bsm(generation_time_us=T0)
    assert v.accept(second, T0 + 100_000) == bsm(generation_time_us=T0 + 100_000)
    # The envelope field by field (msgpack, as tests/v2v/test_messages.py counts the BSM): a
    # fixarray of 6 (1 B), the version (1), the time as uint 32 (5), the signer's digest as
    # bin 8 (2 + 8), the 120 B BSM as bin 8 (2 + 120), the signature r || s as bin 8 (2 + 64)
    # and no certificate, nil (1): 206 B. The first carries the certificate (every 450 ms): its
    # DER, longer than 255 B, as bin 16 (3 + its length) in place of nil.
    assert len(second) == 1 + 1 + 5 + (2 + 8) + (2 + 120) + (2 + 64) + 1 == 206
    der = pki.vehicles[2].der
    assert len(der) > 255 and len(first) == 206 - 1 + 3 + len(der)
    assert v.rejected_total == 0


def test_certificate_in_the_message_is_learned_once(pki: Pki) -> None:
    s = Signer(pki.vehicles[2])
    v = verifier(pki, trusted=False)
    assert v.accept(s.sign(bsm(generation_time_us=T0)), T0) is not None  # carries the cert
    assert v.accept(s.sign(bsm(generation_time_us=T0 + 100_000)), T0 + 100_000) is not None
    fresh = verifier(pki, trusted=False)
    assert fresh.accept(s.sign(bsm(generation_time_us=T0 + 200_000)), T0 + 200_000) is None
    assert fresh.rejected["unknown_signer"] == 1


def rejection(v: Verifier, raw: bytes, now: int = T0) -> str:
    before = dict(v.rejected)
    assert v.accept(raw, now) is None
    changed = [k for k in v.rejected if v.rejected[k] != before.get(k, 0)]
    assert len(changed) == 1
    return changed[0]


def test_each_attack_is_rejected_for_its_reason(pki: Pki, other_pki: Pki) -> None:
    v = verifier(pki)
    genuine = Signer(pki.vehicles[2])
    ok = genuine.sign(bsm(generation_time_us=T0))
    assert v.accept(ok, T0) is not None
    # Forged: another CA's key claiming vehicle 2's certificate digest.
    forger = Signer(other_pki.vehicles[2])
    forger._digest = genuine.digest  # type: ignore[attr-defined]
    forger.cert_period_us = 10**12
    forger._last_cert_us = T0  # type: ignore[attr-defined]
    assert rejection(v, forger.sign(bsm(generation_time_us=T0 + 1000))) == "bad_signature"
    # Another CA's certificate attached: not issued by the platoon CA.
    assert (
        rejection(
            v,
            Signer(other_pki.vehicles[3]).sign(
                bsm(generation_time_us=T0 + 2000),
            ),
        )
        == "bad_certificate"
    )
    # Tampered: one byte of the signed payload changed.
    env = msgspec.msgpack.decode(genuine.sign(bsm(generation_time_us=T0 + 3000)), type=SignedBsm)
    payload = bytearray(env.payload)
    payload[-3] ^= 0x01
    tampered = encode(msgspec.structs.replace(env, payload=bytes(payload)))
    assert rejection(v, tampered, T0 + 3000) == "bad_signature"
    # Replayed: the accepted message again.
    assert rejection(v, ok, T0 + 50_000) == "replay"
    # Stale and future-dated, correctly signed.
    assert rejection(v, genuine.sign(bsm(generation_time_us=T0 - 2_500_000))) == "stale"
    assert rejection(v, genuine.sign(bsm(generation_time_us=T0 + 300_000))) == "future"
    # Impersonation: vehicle 3's key, vehicle 2's id in the payload.
    insider = Signer(pki.vehicles[3])
    assert rejection(v, insider.sign(bsm(generation_time_us=T0 + 4000))) == "impersonation"
    # Wrong platoon, header mismatch, NaN and out of range inside a validly signed payload.
    assert (
        rejection(v, genuine.sign(bsm(generation_time_us=T0 + 5000, platoon_id="p9")))
        == "wrong_platoon"
    )
    raw_nan = msgspec.msgpack.encode(
        [
            float("nan") if f == "accel_mps2" else getattr(bsm(generation_time_us=T0 + 6000), f)
            for f in bsm().__struct_fields__
        ]
    )
    assert rejection(v, _sign_raw(genuine, raw_nan, T0 + 6000)) == "bad_payload"
    mismatch = encode(bsm(generation_time_us=T0 + 1))
    assert rejection(v, _sign_raw(genuine, mismatch, T0 + 7000)) == "header_mismatch"
    # Garbage and an unknown version.
    assert rejection(v, b"\x93\x01\x02") == "malformed"
    env2 = msgspec.msgpack.decode(genuine.sign(bsm(generation_time_us=T0 + 8000)), type=SignedBsm)
    assert rejection(v, encode(msgspec.structs.replace(env2, version=2))) == "version"
    # And the genuine stream goes on.
    assert v.accept(genuine.sign(bsm(generation_time_us=T0 + 100_000)), T0 + 100_000) is not None


def _sign_raw(signer: Signer, payload: bytes, t_us: int) -> bytes:
    """Sign arbitrary payload bytes with a real key (a buggy or compromised member)."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.hazmat.primitives.asymmetric.utils import decode_dss_signature

    from platoon.v2v.security import _HEADER

    header = _HEADER.pack(BSM_VERSION, t_us, signer.digest)
    r, s = decode_dss_signature(signer._key.sign(header + payload, ec.ECDSA(hashes.SHA256())))  # type: ignore[attr-defined]
    return encode(
        SignedBsm(
            BSM_VERSION,
            t_us,
            signer.digest,
            payload,
            r.to_bytes(32, "big") + s.to_bytes(32, "big"),
            None,
        )
    )


def test_fuzzing_100k_random_and_mutated_payloads(pki: Pki) -> None:
    """Nothing escapes accept(); nothing is accepted that a genuine signer did not sign."""
    rng = random.Random(20261213)
    v = verifier(pki)
    signer = Signer(pki.vehicles[2])
    genuine: dict[int, object] = {}
    seeds = []
    for k in range(200):
        t = T0 + k * 100_000
        m = bsm(generation_time_us=t, msg_count=k % 128, accel_mps2=rng.uniform(-3, 3))
        genuine[t] = m
        seeds.append(signer.sign(m))
    accepted = 0
    n = 0
    while n < 100_000:
        kind = n % 4
        if kind == 0:
            raw = rng.randbytes(rng.randrange(0, 300))
        else:
            raw = bytearray(rng.choice(seeds))
            for _ in range(rng.randrange(1, 4)):
                op = rng.randrange(3)
                if op == 0 and raw:
                    raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
                elif op == 1 and raw:
                    del raw[rng.randrange(len(raw)) :]
                else:
                    raw[rng.randrange(len(raw) + 1) : 0] = rng.randbytes(rng.randrange(1, 8))
            raw = bytes(raw)
        out = v.accept(raw, T0 + 10_000_000)
        if out is not None:
            accepted += 1
            assert genuine.get(out.generation_time_us) == out
        n += 1
    assert v.rejected_total + accepted == 100_000
    assert v.rejected["malformed"] > 10_000 and v.rejected["bad_signature"] > 1_000


def test_precheck_on_arrival_changes_no_outcome(pki: Pki) -> None:
    """Checking signatures on arrival (a transport thread's ``precheck``) and looking them up
    in ``accept`` gives every message the outcome ``accept`` alone gives it; what arrives but
    is never delivered (emulated loss) is not kept without bound."""
    rng = random.Random(7)
    signer = Signer(pki.vehicles[2])
    corpus = []
    for k in range(150):
        raw = signer.sign(bsm(generation_time_us=T0 + k * 10_000, msg_count=k % 128))
        corpus.append(raw)
        for _ in range(2):  # a tampered copy: one bit anywhere (signature, header, payload)
            bad = bytearray(raw)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            corpus.append(bytes(bad))
    corpus += [corpus[10], corpus[0]]  # replays
    plain, pre = verifier(pki), verifier(pki)
    for start in range(0, len(corpus), 100):  # a batch arrives, then the loop delivers it
        batch = corpus[start : start + 100]
        for raw in batch:
            with contextlib.suppress(msgspec.DecodeError, msgspec.ValidationError):
                pre.precheck(raw, ENVELOPE_DECODER.decode(raw))
        assert len(pre._checked) > 30  # checked on arrival (the genuine ones at least) ...
        for raw in batch:
            assert pre.accept(raw, T0 + 1_600_000) == plain.accept(raw, T0 + 1_600_000)
        assert not pre._checked  # ... and each outcome used once, at delivery
    assert pre.rejected == plain.rejected and pre.accepted == plain.accepted == 150
    assert plain.rejected["bad_signature"] > 100
    # Arrived, never delivered: at most CHECKED_MAX outcomes are kept.
    for k in range(2 * CHECKED_MAX):
        raw = signer.sign(bsm(generation_time_us=T0 + (200 + k) * 100_000))
        pre.precheck(raw, ENVELOPE_DECODER.decode(raw))
    assert len(pre._checked) == CHECKED_MAX


def test_keys_on_disk_round_trip(tmp_path: Path, pki: Pki) -> None:
    files = {p.name for p in write_pki(tmp_path, pki)}
    assert files == {
        "ca.pem",
        "ca.key",
        "router.pem",
        "router.key",
        "sim.pem",
        "sim.key",
        "dashboard.pem",
        "dashboard.key",
        "veh-1.pem",
        "veh-1.key",
        "veh-2.pem",
        "veh-2.key",
        "veh-3.pem",
        "veh-3.key",
    }
    assert (tmp_path / "veh-1.key").stat().st_mode & 0o077 == 0
    ident = load_identity(tmp_path, "veh-2")
    assert vehicle_id_of(ident.cert) == 2
    assert hashed_id8(ident.der) == Signer(pki.vehicles[2]).digest
    v = Verifier(load_ca(tmp_path), "p1")
    assert v.accept(Signer(ident).sign(bsm(generation_time_us=T0)), T0) is not None
    # The simulator's and the router's certificates chain to the same CA but are no vehicle's:
    # a BSM signed with either is refused.
    for other in (pki.simulator, pki.router):
        assert v.accept(Signer(other).sign(bsm(generation_time_us=T0 + 100_000)), T0) is None


def test_attacks_on_a_running_platoon_change_nothing() -> None:
    """Garbage, forged, tampered, replayed, stale, future-dated and impersonating messages under
    vehicle 2's key, at vehicle 3, every step from 1 s on: all rejected and counted, and the
    control output is bit-for-bit the run without them."""
    cfg = sim_config(vehicles=5, duration_s=20.0, latency_ms=20.0, loss=0.1, burst_len=3.0)
    pki = make_platoon_pki(cfg.platoon, list(range(5)))
    outsider = make_platoon_pki(cfg.platoon, [2])
    stolen_id = Signer(pki.vehicles[2])  # the real key, for stale/future/replay cases
    outsider_own = Signer(outsider.vehicles[2])  # shows its own certificate: another CA's
    forger = Signer(outsider.vehicles[2], cert_period_us=10**15)
    forger._digest = stolen_id.digest  # type: ignore[attr-defined]  # claims vehicle 2's cert
    forger._last_cert_us = 0  # type: ignore[attr-defined]
    insider = BsmSender(Signer(pki.vehicles[4]), 4, cfg.platoon, 4, 4.87, 1.85)
    rng = random.Random(7)
    sent = [0]

    def inject(t: float) -> list[tuple[int, int, bytes]]:
        if t < 3.5:  # sim time starts at 0: a stale (> 2 s old) message needs t > 2 s
            return []
        us = round(t * 1e6)
        k = round(t * 100)
        if k % 10 != 3:  # a burst of attacks between two genuine BSMs
            return []
        attacks = [
            rng.randbytes(40),
            forger.sign(
                bsm(vehicle_id=2, platoon_id=cfg.platoon, generation_time_us=us, accel_mps2=-8.0)
            ),
            stolen_id.sign(
                bsm(vehicle_id=2, platoon_id=cfg.platoon, generation_time_us=us - 500_000)
            ),
            stolen_id.sign(
                bsm(vehicle_id=2, platoon_id=cfg.platoon, generation_time_us=us - 3_000_000)
            ),
            stolen_id.sign(
                bsm(
                    vehicle_id=2,
                    platoon_id=cfg.platoon,
                    generation_time_us=us + 900_000,
                    accel_mps2=-9.0,
                )
            ),
            insider.sign(
                insider.compose(us, 0.0, 10.0, -8.0, -8.0, "cacc", True)
            ),  # vehicle 4 posing as 2
            outsider_own.sign(bsm(vehicle_id=2, platoon_id=cfg.platoon, generation_time_us=us)),
        ]
        env = msgspec.msgpack.decode(attacks[1], type=SignedBsm)
        tampered = bytearray(env.payload)
        tampered[-10] ^= 0xFF
        attacks.append(encode(msgspec.structs.replace(env, payload=bytes(tampered))))
        sent[0] += len(attacks)
        return [(3, 2, raw) for raw in attacks]

    clean = run_inproc(cfg, pki=pki)
    attacked = run_inproc(cfg, pki=pki, inject=inject)
    for name in ("x_m", "v_mps", "a_mps2", "throttle", "brake_mps2", "a_des_mps2"):
        assert np.array_equal(getattr(clean.trace, name), getattr(attacked.trace, name)), name
    reasons = attacked.v2v.rejected_by_reason
    assert clean.v2v.rejected == 0
    # Each one counted once, or lost by the emulated radio like any message that passes the
    # screening on arrival. A stale copy is older than the sender's newest verified message:
    # screened out on arrival as a replay, before its signature is checked; beyond the
    # sender's signature-check budget, the rest are not checked at all.
    lost = attacked.v2v.lost - clean.v2v.lost
    assert attacked.v2v.rejected + lost == sent[0] and lost < 0.2 * sent[0]
    for reason in (
        "malformed",
        "bad_signature",
        "bad_certificate",
        "replay",
        "future",
        "impersonation",
        "rate_limited",
    ):
        assert reasons.get(reason, 0) > 0, reasons
