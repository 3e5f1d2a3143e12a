"""A vehicle's run configuration from the world, over Zenoh, signed by the simulator.

An agent started with ``--id``, ``--certs`` and an endpoint asks the world for its run
configuration (a Zenoh query on ``protocol.config_key``, with a fresh nonce in its parameters);
the world answers with the configuration as TOML, signed with the simulator's key (CN ``sim``,
issued by the platoon CA), the signature covering the vehicle id, the nonce and the TOML. The
agent accepts an answer only if

- the certificate that comes with it chains to the platoon CA, is valid now, and names the
  simulator (CN ``sim``) of this platoon (O = platoon): no vehicle, no router, no other CA;
- the ECDSA P-256 signature holds over (domain, vehicle id, nonce, TOML): a configuration
  recorded for another vehicle or another query does not verify;
- the TOML is a valid ``AgentRunConfig`` for this vehicle.

So that nobody but the simulator can hand an agent a different headway. Any other answer is
refused with a one-line reason; ``--config FILE`` still overrides the fetch.
"""

from __future__ import annotations

import datetime as dt
import secrets
import struct
import threading
import time

import msgspec
import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec

from platoon.agent.protocol import AgentRunConfig, config_key
from platoon.config import decode_toml, to_toml
from platoon.errors import ConfigError, PlatoonError
from platoon.v2v.pki import SIMULATOR_CN, Identity, common_name_of, platoon_of

DOMAIN = b"platoon-run-config/1"
NONCE_BYTES = 16
# After an answer that does not verify, keep asking this long for one that does (the world may
# be a moment behind an impostor) before refusing.
REFUSED_WAIT_S = 3.0
_ID = struct.Struct(">H")


class JoinError(PlatoonError):
    """No run configuration came from the world, or none that this agent can accept."""


class SignedRunConfig(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    vehicle_id: int
    nonce: bytes
    config_toml: bytes
    certificate: bytes  # the signer's X.509 certificate, DER
    signature: bytes  # ECDSA P-256 (DER) over DOMAIN + vehicle id + nonce + config_toml


_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(SignedRunConfig)


def _signed_bytes(vehicle_id: int, nonce: bytes, config_toml: bytes) -> bytes:
    return DOMAIN + _ID.pack(vehicle_id) + nonce + config_toml


def sign_run_config(run: AgentRunConfig, identity: Identity, nonce: bytes) -> bytes:
    """The world's answer to vehicle ``run.agent.vehicle_id``'s query with ``nonce``."""
    vid = run.agent.vehicle_id
    toml = to_toml(run)
    sig = identity.key.sign(_signed_bytes(vid, nonce, toml), ec.ECDSA(hashes.SHA256()))
    cert = identity.cert.public_bytes(serialization.Encoding.DER)
    return _ENCODER.encode(SignedRunConfig(vid, nonce, toml, cert, sig))


def verify_run_config(
    raw: bytes,
    ca: x509.Certificate,
    platoon: str,
    vehicle_id: int,
    nonce: bytes,
    now: dt.datetime | None = None,
) -> AgentRunConfig:
    """The configuration in ``raw`` if the simulator of ``platoon`` signed it for this vehicle
    and this query; ConfigError with the reason otherwise."""
    try:
        env = _DECODER.decode(raw)
    except (msgspec.DecodeError, msgspec.ValidationError):
        raise ConfigError("run configuration: not a signed configuration") from None
    try:
        cert = x509.load_der_x509_certificate(env.certificate)
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise ConfigError(
            "run configuration: signed by a certificate the platoon CA did not issue"
        ) from None
    cn = common_name_of(cert)
    if cn != SIMULATOR_CN or platoon_of(cert) != platoon:
        raise ConfigError(
            f"run configuration: signed by {cn or 'an unnamed certificate'!r} of platoon "
            f"{platoon_of(cert)!r}, not by the simulator of platoon {platoon!r}"
        )
    when = now or dt.datetime.now(dt.UTC)
    if not cert.not_valid_before_utc <= when <= cert.not_valid_after_utc:
        raise ConfigError("run configuration: the simulator's certificate is not valid now")
    key = cert.public_key()
    if not isinstance(key, ec.EllipticCurvePublicKey):
        raise ConfigError("run configuration: the simulator's key is not an EC key")
    if env.vehicle_id != vehicle_id or env.nonce != nonce:
        raise ConfigError(
            f"run configuration: made for vehicle {env.vehicle_id} or another query, "
            f"not this one of vehicle {vehicle_id}"
        )
    try:
        key.verify(
            env.signature,
            _signed_bytes(env.vehicle_id, env.nonce, env.config_toml),
            ec.ECDSA(hashes.SHA256()),
        )
    except InvalidSignature:
        raise ConfigError("run configuration: the signature does not hold") from None
    run = decode_toml(env.config_toml, AgentRunConfig, "run configuration")
    if run.agent.vehicle_id != vehicle_id or run.agent.platoon != platoon:
        raise ConfigError(
            f"run configuration is for vehicle {run.agent.vehicle_id} of platoon "
            f"{run.agent.platoon!r}, not vehicle {vehicle_id} of {platoon!r}"
        )
    return run


def fetch_run_config(
    session: zenoh.Session,
    platoon: str,
    vehicle_id: int,
    ca: x509.Certificate,
    timeout_s: float = 30.0,
    stop: threading.Event | None = None,
) -> AgentRunConfig:
    """Ask the world for this vehicle's configuration until one verifies or ``timeout_s``
    passes. If only answers that do not verify come (for ``REFUSED_WAIT_S``), they are refused:
    ConfigError with the first one's reason; no answer at all is a JoinError."""
    deadline = time.monotonic() + timeout_s
    refused: ConfigError | None = None
    refused_at = 0.0
    while time.monotonic() < deadline:
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt  # SIGTERM or Ctrl-C while waiting: "interrupted", 130
        nonce = secrets.token_bytes(NONCE_BYTES)
        replies = session.get(
            f"{config_key(platoon, vehicle_id)}?nonce={nonce.hex()}",
            # every answer, not one per key: an impostor's must not hide the world's
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=min(2.0, max(0.1, deadline - time.monotonic())),
        )
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                return verify_run_config(
                    reply.ok.payload.to_bytes(), ca, platoon, vehicle_id, nonce
                )
            except ConfigError as exc:
                if refused is None:
                    refused, refused_at = exc, time.monotonic()
        if refused is not None and time.monotonic() - refused_at > REFUSED_WAIT_S:
            raise refused  # only answers that do not verify, for a while: say why
        time.sleep(0.2)  # nobody answered yet (or no one we trust): the world may not be up
    if refused is not None:
        raise refused
    raise JoinError(
        f"no run configuration for vehicle {vehicle_id} of platoon {platoon!r} within "
        f"{timeout_s:.0f} s (is platoon-sim running, and reachable at the given endpoint?)"
    )


def nonce_of(parameters: str) -> bytes | None:
    """The nonce an agent's query carries (``nonce=<hex>``), or None."""
    for part in parameters.split(";"):
        name, _, value = part.partition("=")
        if name == "nonce":
            try:
                nonce = bytes.fromhex(value)
            except ValueError:
                return None
            return nonce if len(nonce) == NONCE_BYTES else None
    return None
