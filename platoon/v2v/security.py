"""IEEE 1609.2-style signing and verification of BSMs and platoon management messages
(``platoon.v2v.management``) with ECDSA P-256 (the platoon's certificates are
``platoon.v2v.pki``'s). The envelope's version, which the signature covers, says which of the two
a message is; each stream has its own replay check per signer.

- ``Signer``: signs (version, generation time, signer digest) + payload; attaches the full
  certificate every ``cert_period_us`` (1609.2 sends it every 450 ms for BSMs).
- ``Verifier``: accepts a message only if the signer chains to the platoon CA, the signature
  holds, it is neither older than 2 s nor more than 220 ms in the future, it is not a replay
  (per signer: generation time strictly increasing), the payload is well formed, and its
  vehicle id and platoon are the certificate's. Every rejection is counted by reason; nothing
  is raised. ``precheck`` lets a transport thread check the signature when a message arrives
  (as a radio's security module does), so the control loop's ``accept`` only looks the outcome
  up; the outcome is the same, since a signature's validity depends on the bytes alone.
"""

from __future__ import annotations

import datetime as dt
import struct
from collections import Counter, OrderedDict
from dataclasses import dataclass

import msgspec
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import (
    decode_dss_signature,
    encode_dss_signature,
)

from platoon.v2v.management import PMM_DECODER, PMM_VERSION, Pmm, encode_pmm
from platoon.v2v.messages import (
    BSM_DECODER,
    BSM_VERSION,
    ENVELOPE_DECODER,
    Bsm,
    SignedBsm,
    encode,
)
from platoon.v2v.pki import Identity, hashed_id8, platoon_of, vehicle_id_of

MAX_AGE_US = 2_000_000  # 1609.2 BSM: older than 2 s is stale
MAX_FUTURE_US = 220_000  # ... more than 220 ms in the future is rejected
CERT_PERIOD_US = 450_000  # full certificate every 450 ms
CHECKED_MAX = 256  # signature outcomes kept between arrival and delivery (precheck)
_HEADER = struct.Struct(">BQ8s")
# ECDSA with SHA-256 (1609.2's for P-256): one immutable algorithm object for every signature
# and check (building one costs about a tenth of a verification).
_ECDSA_SHA256 = ec.ECDSA(hashes.SHA256())

REJECT_REASONS = (
    "malformed",  # not a SignedBsm
    "version",  # unknown envelope or payload version
    "unknown_signer",  # digest not known and no usable certificate attached
    "bad_certificate",  # attached certificate not issued by the platoon CA, expired, ...
    "bad_signature",
    "stale",
    "future",
    "replay",
    "bad_payload",  # signature fine, payload not a valid Bsm (NaN, out of range, ...)
    "header_mismatch",  # payload generation time differs from the signed header
    "impersonation",  # payload vehicle id is not the certificate's
    "wrong_platoon",
    # screened out on arrival, before any signature is checked (NeighbourTable.screen)
    "oversize",  # more bytes than any BSM has
    "rate_limited",  # beyond what the sender's radio can send: its signature is not checked
)


def _signature_holds(env: SignedBsm, key: ec.EllipticCurvePublicKey) -> bool:
    header = _HEADER.pack(env.version, env.generation_time_us, env.signer)
    sig = env.signature
    r, s = int.from_bytes(sig[:32], "big"), int.from_bytes(sig[32:], "big")
    try:
        key.verify(encode_dss_signature(r, s), header + env.payload, _ECDSA_SHA256)
    except (InvalidSignature, ValueError):
        return False
    return True


class Signer:
    """Signs BSMs for one vehicle."""

    __slots__ = (
        "_cert_der", "_digest", "_key", "_last_cert_us", "_last_pmm_us", "cert_period_us",
        "signing",
    )  # fmt: skip

    def __init__(
        self, identity: Identity, cert_period_us: int = CERT_PERIOD_US, signing: bool = True
    ) -> None:
        """``signing=False`` leaves the signature zero (parameter sweeps in one process only;
        every receiver must then be a Verifier with ``check_signatures=False``)."""
        self.signing = signing
        self._key = identity.key
        self._cert_der = identity.der
        self._digest = hashed_id8(self._cert_der)
        self._last_cert_us = -(2**62)
        self._last_pmm_us = -1
        self.cert_period_us = cert_period_us

    @property
    def digest(self) -> bytes:
        return self._digest

    def sign(self, bsm: Bsm) -> bytes:
        return self._seal(BSM_VERSION, bsm.generation_time_us, encode(bsm), False)

    def sign_pmm(self, msgs: list[Pmm], t_us: int) -> bytes:
        """What the vehicle says at ``t_us`` (one bundle of management messages), signed, with
        the certificate always (they are few, and their receiver may never have heard the
        sender's BSMs). A second bundle at the same instant would be a replay to its receivers:
        its time is moved on by a microsecond (a signer's times must grow)."""
        t_us = max(t_us, self._last_pmm_us + 1)
        self._last_pmm_us = t_us
        return self._seal(PMM_VERSION, t_us, encode_pmm(msgs), True)

    def _seal(self, version: int, t: int, payload: bytes, with_cert: bool) -> bytes:
        if self.signing:
            header = _HEADER.pack(version, t, self._digest)
            der = self._key.sign(header + payload, _ECDSA_SHA256)
            r, s = decode_dss_signature(der)
        else:
            r = s = 0
        cert = None
        if with_cert:
            cert = self._cert_der
        elif t - self._last_cert_us >= self.cert_period_us:
            cert = self._cert_der
            self._last_cert_us = t
        env = SignedBsm(
            version,
            t,
            self._digest,
            payload,
            r.to_bytes(32, "big") + s.to_bytes(32, "big"),
            cert,
        )
        return encode(env)


@dataclass
class _Known:
    vehicle_id: int
    public_key: ec.EllipticCurvePublicKey
    last_time_us: int = -1  # of its newest BSM accepted
    last_pmm_us: int = -1  # ... and management message


class Verifier:
    """Checks received BSMs against the platoon CA; counts rejections by reason."""

    def __init__(
        self,
        ca_cert: x509.Certificate,
        platoon: str,
        trusted: list[x509.Certificate] | None = None,
        now_wall: dt.datetime | None = None,
        check_signatures: bool = True,
    ) -> None:
        self._check = check_signatures
        self._ca = ca_cert
        self._platoon = platoon
        self._now_wall = now_wall
        self._known: dict[bytes, _Known] = {}
        # Signature outcomes checked on arrival (``precheck``), by message bytes; bounded, since
        # an emulated loss may drop a message before ``accept`` sees it.
        self._checked: OrderedDict[bytes, bool] = OrderedDict()
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        for cert in trusted or []:
            self._learn(cert.public_bytes(serialization.Encoding.DER), cert)

    def _learn(self, der: bytes, cert: x509.Certificate | None = None) -> _Known | None:
        """Add a certificate if it is a vehicle of this platoon issued by the platoon CA."""
        try:
            cert = cert or x509.load_der_x509_certificate(der)
            cert.verify_directly_issued_by(self._ca)
        except (ValueError, TypeError, InvalidSignature):
            return None
        now = self._now_wall or dt.datetime.now(dt.UTC)
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            return None
        vid = vehicle_id_of(cert)
        key = cert.public_key()
        if (
            vid is None
            or platoon_of(cert) != self._platoon
            or not isinstance(key, ec.EllipticCurvePublicKey)
        ):
            return None
        known = _Known(vid, key)
        self._known[hashed_id8(der)] = known
        return known

    def precheck(self, raw: bytes, env: SignedBsm) -> tuple[int, bool] | None:
        """Check the signature of a message that just arrived (``env`` decoded from ``raw``),
        for ``accept`` to use: (the signer's vehicle id, whether it holds), or None if it could
        not be checked here (signatures off, another version, a signer not yet known: it
        learns no certificate; ``accept`` does). It counts nothing."""
        if not self._check or env.version != BSM_VERSION:
            return None
        known = self._known.get(env.signer)
        if known is None:
            return None
        ok = self._checked[raw] = _signature_holds(env, known.public_key)
        while len(self._checked) > CHECKED_MAX:
            self._checked.popitem(last=False)
        return known.vehicle_id, ok

    def known_forged(self, raw: bytes) -> bool:
        """Whether these very bytes failed a signature check here lately (``precheck``): a
        copy of them fails again, and costs a lookup."""
        return self._checked.get(raw) is False

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def accept(self, raw: bytes, now_us: int) -> Bsm | None:
        """The verified BSM, or None (the reason is counted)."""
        opened = self._open(raw, now_us, BSM_VERSION)
        if opened is None:
            return None
        known, env = opened
        t = env.generation_time_us
        if t <= known.last_time_us:
            self._reject("replay")
            return None
        try:
            bsm = BSM_DECODER.decode(env.payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            self._reject("bad_payload")
            return None
        if bsm.version != BSM_VERSION:
            self._reject("version")
            return None
        if bsm.generation_time_us != t:
            self._reject("header_mismatch")
            return None
        if bsm.vehicle_id != known.vehicle_id:
            self._reject("impersonation")
            return None
        if bsm.platoon_id != self._platoon:
            self._reject("wrong_platoon")
            return None
        known.last_time_us = t
        self.accepted += 1
        return bsm

    def accept_pmm(self, raw: bytes, now_us: int) -> tuple[int, list[Pmm]] | None:
        """A verified bundle of platoon management messages with its signer's vehicle id, or
        None (the reason is counted). Whether that signer may say it is the protocol's to judge
        (``platoon.agent.membership``)."""
        opened = self._open(raw, now_us, PMM_VERSION)
        if opened is None:
            return None
        known, env = opened
        t = env.generation_time_us
        if t <= known.last_pmm_us:
            self._reject("replay")
            return None
        try:
            msg = PMM_DECODER.decode(env.payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            self._reject("bad_payload")
            return None
        known.last_pmm_us = t
        self.accepted += 1
        return known.vehicle_id, msg

    def _open(self, raw: bytes, now_us: int, version: int) -> tuple[_Known, SignedBsm] | None:
        """The envelope of a message of ``version`` and its signer, if the signer chains to
        the CA, the signature holds and it is neither stale nor from the future."""
        try:
            env = ENVELOPE_DECODER.decode(raw)
        except (msgspec.DecodeError, msgspec.ValidationError):
            self._reject("malformed")
            return None
        if env.version != version:
            self._reject("version")
            return None
        known = self._known.get(env.signer)
        if known is None:
            if env.certificate is None:
                self._reject("unknown_signer")
                return None
            if hashed_id8(env.certificate) != env.signer:
                self._reject("bad_certificate")
                return None
            known = self._learn(env.certificate)
            if known is None:
                self._reject("bad_certificate")
                return None
        if self._check:
            ok = self._checked.pop(raw, None)
            if not (_signature_holds(env, known.public_key) if ok is None else ok):
                self._reject("bad_signature")
                return None
        t = env.generation_time_us
        if now_us - t > MAX_AGE_US:
            self._reject("stale")
            return None
        if t - now_us > MAX_FUTURE_US:
            self._reject("future")
            return None
        return known, env
