"""The platoon's certificates: a CA, per-vehicle keys and X.509 certificates, and their files.

``make_platoon_pki`` / ``write_pki``: a platoon CA and, per vehicle, a key and an X.509
certificate (CN ``veh-<id>``, O = platoon; clientAuth and serverAuth so the same pair serves
Zenoh mTLS in peer mode), plus a router pair and the simulator's (CN ``sim``: its identity towards
a router, and the signer of the run configuration it hands the agents). File names: ``ca.pem``,
``ca.key``, ``veh-<id>.pem``, ``veh-<id>.key``, ``router.pem``, ``router.key``, ``sim.pem``,
``sim.key``, and ``dashboard.pem``, ``dashboard.key`` (CN ``dashboard``: the dashboard's identity
towards a router, whose ACL lets it read and nothing else). A car holds its own key, the CA and
its platoon's public certificates.

``platoon-keys init DIR --platoon P --vehicles 1,2,...`` (``main``) writes such a folder.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import ipaddress
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from platoon.cmdline import Parser, guarded
from platoon.errors import ConfigError, InputError

_CN = re.compile(r"^veh-(\d{1,5})$")


def hashed_id8(cert_der: bytes) -> bytes:
    """1609.2 HashedId8: the low-order 8 bytes of SHA-256 over the certificate."""
    return hashlib.sha256(cert_der).digest()[-8:]


@dataclass(frozen=True)
class Identity:
    """A private key and its certificate."""

    key: ec.EllipticCurvePrivateKey
    cert: x509.Certificate

    @property
    def der(self) -> bytes:
        return self.cert.public_bytes(serialization.Encoding.DER)


SIMULATOR_CN = "sim"
DASHBOARD_CN = "dashboard"


@dataclass(frozen=True)
class Pki:
    platoon: str
    ca: Identity
    vehicles: dict[int, Identity]
    router: Identity
    simulator: Identity  # CN "sim": the world's Zenoh identity when a run crosses a router
    dashboard: Identity | None = None  # CN "dashboard": a read-only watcher behind a router


def _name(cn: str, platoon: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, platoon),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _issue(
    subject_cn: str, platoon: str, ca: Identity | None, days: int, now: dt.datetime
) -> Identity:
    key = ec.generate_private_key(ec.SECP256R1())
    subject = _name(subject_cn, platoon)
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca.cert.subject if ca else subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(hours=1))
        .not_valid_after(now + dt.timedelta(days=days))
    )
    if ca is None:
        builder = builder.add_extension(x509.BasicConstraints(ca=True, path_length=0), True)
        builder = builder.add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False), True
        )
        signing_key = key
    else:
        builder = builder.add_extension(x509.BasicConstraints(ca=False, path_length=None), True)
        builder = builder.add_extension(
            x509.KeyUsage(True, False, False, False, False, False, False, False, False), True
        )
        builder = builder.add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]
            ),
            False,
        )
        builder = builder.add_extension(
            x509.SubjectAlternativeName(
                [
                    x509.DNSName(subject_cn),
                    x509.DNSName("localhost"),
                    x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                ]
            ),
            False,
        )
        signing_key = ca.key
    cert = builder.sign(signing_key, hashes.SHA256())
    return Identity(key, cert)


def make_platoon_pki(platoon: str, vehicle_ids: list[int], days: int = 365) -> Pki:
    now = dt.datetime.now(dt.UTC)
    ca = _issue(f"{platoon} platoon CA", platoon, None, days, now)
    vehicles = {vid: _issue(f"veh-{vid}", platoon, ca, days, now) for vid in vehicle_ids}
    router = _issue("router", platoon, ca, days, now)
    return Pki(
        platoon, ca, vehicles, router, _issue(SIMULATOR_CN, platoon, ca, days, now),
        _issue(DASHBOARD_CN, platoon, ca, days, now),
    )  # fmt: skip


def _write_pair(folder: Path, stem: str, ident: Identity) -> None:
    (folder / f"{stem}.pem").write_bytes(ident.cert.public_bytes(serialization.Encoding.PEM))
    key_path = folder / f"{stem}.key"
    key_path.write_bytes(
        ident.key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    os.chmod(key_path, 0o600)


def write_pki(folder: Path, pki: Pki) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    _write_pair(folder, "ca", pki.ca)
    for vid, ident in pki.vehicles.items():
        _write_pair(folder, f"veh-{vid}", ident)
    _write_pair(folder, "router", pki.router)
    _write_pair(folder, SIMULATOR_CN, pki.simulator)
    if pki.dashboard is not None:
        _write_pair(folder, DASHBOARD_CN, pki.dashboard)
    return sorted(folder.iterdir())


def load_identity(folder: Path, stem: str) -> Identity:
    try:
        cert = x509.load_pem_x509_certificate((folder / f"{stem}.pem").read_bytes())
        key = serialization.load_pem_private_key((folder / f"{stem}.key").read_bytes(), None)
    except FileNotFoundError as exc:
        raise InputError(f"certificates: {exc.filename} is missing") from None
    except ValueError as exc:
        raise InputError(f"certificates: {folder / stem}: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise InputError(f"certificates: {folder / stem}.key is not an EC key")
    return Identity(key, cert)


def load_ca(folder: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    except FileNotFoundError:
        raise InputError(f"certificates: {folder / 'ca.pem'} is missing") from None
    except ValueError as exc:
        raise InputError(f"certificates: {folder / 'ca.pem'}: {exc}") from None


def load_vehicle_certs(folder: Path) -> dict[int, x509.Certificate]:
    """Every ``veh-<id>.pem`` in a platoon-keys folder, by vehicle id (certificates only: a car
    holds its own private key and its platoon's public certificates)."""
    certs: dict[int, x509.Certificate] = {}
    for pem in sorted(folder.glob("veh-*.pem")):
        try:
            cert = x509.load_pem_x509_certificate(pem.read_bytes())
        except ValueError as exc:
            raise InputError(f"certificates: {pem}: {exc}") from None
        vid = vehicle_id_of(cert)
        if vid is None:
            raise InputError(f"certificates: {pem}: common name is not veh-<id>")
        certs[vid] = cert
    return certs


def common_name_of(cert: x509.Certificate) -> str:
    """The certificate's CN ("veh-3", "sim", "router"), or "" without one."""
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(cns[0].value) if cns else ""


def vehicle_id_of(cert: x509.Certificate) -> int | None:
    m = _CN.match(common_name_of(cert))
    return int(m.group(1)) if m else None


def platoon_of(cert: x509.Certificate) -> str | None:
    orgs = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)
    return str(orgs[0].value) if orgs else None


def _vehicle_list(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of vehicle ids: {text!r}") from None
    if not ids or any(not 0 <= i <= 65535 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"vehicle ids must be distinct, 0..65535: {text!r}")
    return ids


def main(argv: Sequence[str] | None = None) -> int:
    """``platoon-keys init DIR --platoon P --vehicles 1,2,...``"""
    p = Parser(prog="platoon-keys", description="Make a platoon CA and per-vehicle keys.")
    sub = p.add_subparsers(dest="command", required=True)
    init = sub.add_parser("init", help="write ca.pem, veh-<id>.pem/.key, router and sim pairs")
    init.error = p.error  # type: ignore[method-assign]  # one line, exit 2
    init.add_argument("dir", type=Path)
    init.add_argument("--platoon", required=True)
    init.add_argument("--vehicles", required=True, type=_vehicle_list, metavar="1,2,...")
    init.add_argument("--days", type=int, default=365, help="validity (default 365)")
    init.add_argument("--force", action="store_true", help="overwrite existing keys")
    args = p.parse_args(argv)

    def run() -> int:
        if args.days < 1:
            raise ConfigError(f"--days must be at least 1 (got {args.days})")
        if args.dir.exists() and not args.dir.is_dir():
            raise InputError(f"{args.dir}: exists and is not a folder")
        if (args.dir / "ca.key").exists() and not args.force:
            raise InputError(f"{args.dir}: already holds a platoon CA (use --force to replace it)")
        files = write_pki(args.dir, make_platoon_pki(args.platoon, args.vehicles, args.days))
        print(f"wrote {len(files)} files to {args.dir}: " + ", ".join(f.name for f in files))
        return 0

    return guarded(run)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
