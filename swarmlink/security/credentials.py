"""A swarm's credentials: its own certificate authority, and a certificate and key per identity.

This module owns the credential files: making them (``make_credentials``), finding them
(``CredentialLayout``) and checking them before anything starts (``check_credentials``). It uses
the ``cryptography`` package for every cryptographic step (no hand-made crypto); it must not
open sockets or know about Zenoh (``transport/zenoh_security.py`` turns the files into TLS links).

Layout of a credentials folder (``swarmlink credentials MISSION --out DIR``)::

    DIR/ca.pem                       the swarm's CA certificate: every identity needs it
    DIR/ca-key.pem                   the CA's private key: keep it on the ground station, never
                                     on a vehicle (whoever holds it can speak for any vehicle)
    DIR/vehicles/<id>/cert.pem       vehicle <id>'s certificate, common name <id>
    DIR/vehicles/<id>/key.pem        its private key
    DIR/router/cert.pem, key.pem     the router's (common name ``@router``)
    DIR/monitor/cert.pem, key.pem    the ground monitor's (common name ``@monitor``)
    DIR/groups/<k>/cert.pem, key.pem one agent process that flies several vehicles
                                     (``--vehicles-per-process``; common name ``@group-<k>``)

An agent process that flies several vehicles holds one Zenoh session for all of them, and a
session has one TLS identity, so such a process needs a certificate of its own that may speak
for exactly its vehicles. The vehicles it may speak for are in the certificate itself (subject
alternative names ``urn:swarmlink:vehicle:<id>``), signed by the CA like everything else, so
no unsigned file can widen what a group may say. Only ``swarmlink run`` makes groups, for its
own simulated swarms; a field vehicle has one agent and its own certificate.

Vehicle ids are ``[A-Za-z0-9_-]{1,64}`` (messages.py), so the ``@`` of the router's and the
monitor's common names keeps them apart from any vehicle. Each swarm gets its own CA, so another
swarm's certificates do not verify here. Private keys are written with mode 0600 and their
folders 0700; ``check_credentials`` refuses a key that others may read.

Keys are ECDSA P-256 and certificates are X.509 v3 signed with SHA-256, the pair every TLS
stack (rustls in Zenoh included) takes.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarmlink.errors import MissionError

__all__ = [
    "GROUP_PREFIX",
    "MONITOR_IDENTITY",
    "ROUTER_IDENTITY",
    "CredentialError",
    "CredentialLayout",
    "check_credentials",
    "group_vehicles",
    "survey_credentials",
    "make_credentials",
]

ROUTER_IDENTITY: Final = "@router"
"""Common name of the router's certificate."""
MONITOR_IDENTITY: Final = "@monitor"
"""Common name of the ground monitor's certificate."""
GROUP_PREFIX: Final = "@group-"
"""Common names of process groups: ``@group-<k>`` (module docstring)."""
_VEHICLE_URN: Final = "urn:swarmlink:vehicle:"

DEFAULT_VALID_DAYS: Final = 365
_CLOCK_SKEW: Final = dt.timedelta(minutes=5)
"""Certificates start this long before they are made, so a vehicle whose clock is a little
behind the ground station's does not find them not yet valid."""


class CredentialError(MissionError):
    """A credential file is missing, unreadable, or breaks a rule; the message names the file
    and the rule. A user-fixable input like a bad mission file (exit code 2)."""


@dataclass(frozen=True)
class CredentialLayout:
    """Where each file of a credentials folder is (module docstring)."""

    root: Path

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca-key.pem"

    def folder(self, identity: str) -> Path:
        if identity == ROUTER_IDENTITY:
            return self.root / "router"
        if identity == MONITOR_IDENTITY:
            return self.root / "monitor"
        if identity.startswith(GROUP_PREFIX):
            return self.root / "groups" / identity[len(GROUP_PREFIX):]
        return self.root / "vehicles" / identity

    def group_identities(self) -> tuple[str, ...]:
        """The process groups' common names whose certificates are in this folder, sorted."""
        folder = self.root / "groups"
        if not folder.is_dir():
            return ()
        return tuple(sorted(f"{GROUP_PREFIX}{p.name}" for p in folder.iterdir()
                            if (p / "cert.pem").is_file()))

    def cert(self, identity: str) -> Path:
        return self.folder(identity) / "cert.pem"

    def key(self, identity: str) -> Path:
        return self.folder(identity) / "key.pem"


def _name(common_name: str, swarm: str) -> x509.Name:
    return x509.Name([
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"swarmlink swarm {swarm}"),
        x509.NameAttribute(NameOID.COMMON_NAME, common_name),
    ])


def _write_private(path: Path, data: bytes) -> None:
    """Write a secret: created 0600 (never readable by others, not even for an instant)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(path.parent, 0o700)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_public(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    os.chmod(path, 0o644)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_credentials(
    out_dir: str | os.PathLike[str],
    swarm: str,
    vehicle_ids: Sequence[str],
    *,
    valid_days: float = DEFAULT_VALID_DAYS,
    now: dt.datetime | None = None,
    hosts: Sequence[str] = ("localhost", "127.0.0.1"),
    groups: Sequence[Sequence[str]] = (),
) -> CredentialLayout:
    """Make a new CA and a certificate and key for every vehicle, the router and the monitor.

    Args:
        out_dir: the credentials folder; created if missing. Existing files are replaced.
        swarm: the mission's name (in every certificate's organisation).
        vehicle_ids: the mission's vehicle ids.
        valid_days: how long the certificates are valid from ``now``.
        now: when they start (UTC); None: now.
        hosts: names and IP addresses put in every certificate's subject alternative names,
            for TLS stacks that check the name of the host they connect to.
        groups: the vehicles of each agent process that flies several (``@group-1``, ...).
    """
    start = (now or dt.datetime.now(dt.timezone.utc)) - _CLOCK_SKEW
    end = start + _CLOCK_SKEW + dt.timedelta(days=valid_days)
    layout = CredentialLayout(Path(out_dir))
    layout.root.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(f"swarmlink CA {swarm}", swarm)
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name).issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False,
                                     encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(layout.ca_key, _key_pem(ca_key))
    _write_public(layout.ca_cert, ca_cert.public_bytes(serialization.Encoding.PEM))
    sans: list[x509.GeneralName] = []
    for host in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    speaks_for: dict[str, Sequence[str]] = {
        f"{GROUP_PREFIX}{k}": group for k, group in enumerate(groups, start=1)}
    for identity in (*vehicle_ids, ROUTER_IDENTITY, MONITOR_IDENTITY, *speaks_for):
        names = sans + [x509.UniformResourceIdentifier(f"{_VEHICLE_URN}{vid}")
                        for vid in speaks_for.get(identity, ())]
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(identity, swarm)).issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            # Every identity is both a TLS server (it listens) and a client (it connects).
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        _write_private(layout.key(identity), _key_pem(key))
        _write_public(layout.cert(identity), cert.public_bytes(serialization.Encoding.PEM))
    return layout


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise CredentialError(f"{path}: {what} is missing; make the swarm's credentials with "
                              "'swarmlink credentials MISSION --out DIR'") from None
    except OSError as exc:
        raise CredentialError(f"{path}: {what} cannot be read: {exc.strerror}") from None


def _load_cert(path: Path, what: str) -> x509.Certificate:
    data = _read(path, what)
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise CredentialError(f"{path}: {what} is not a PEM X.509 certificate") from None


def _common_name(cert: x509.Certificate) -> str | None:
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else None


def group_vehicles(layout: CredentialLayout, identity: str) -> tuple[str, ...]:
    """The vehicles a process group's certificate may speak for (module docstring).

    Raises:
        CredentialError: the certificate is missing or unreadable.
    """
    cert = _load_cert(layout.cert(identity), f"{identity}'s certificate")
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return ()
    return tuple(uri[len(_VEHICLE_URN):] for uri in sans.get_values_for_type(
        x509.UniformResourceIdentifier) if uri.startswith(_VEHICLE_URN))


def _check_validity(path: Path, cert: x509.Certificate, now: dt.datetime) -> None:
    if now < cert.not_valid_before_utc:
        raise CredentialError(f"{path}: the certificate is not valid before "
                              f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (this machine's "
                              "clock is behind, or the certificate is from the future)")
    if now > cert.not_valid_after_utc:
        raise CredentialError(f"{path}: the certificate expired on "
                              f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC; make new credentials")


def check_credentials(
    root: str | os.PathLike[str],
    identities: Sequence[str],
    *,
    now: dt.datetime | None = None,
) -> CredentialLayout:
    """Check that ``identities`` can speak on this swarm's bus with the files under ``root``.

    For the CA and each identity: the files exist and are readable; the certificate is PEM, is
    valid now, names the identity as its common name and is signed by this CA; the key is a
    private key matching the certificate that nobody but its owner may read. The CA's own key
    is not needed (and should not be on a vehicle).

    Raises:
        CredentialError: the first problem, naming the file and the rule.
    """
    now = now or dt.datetime.now(dt.timezone.utc)
    layout = CredentialLayout(Path(root))
    if not layout.root.is_dir():
        raise CredentialError(f"{layout.root}: the credentials folder does not exist; make it with "
                              "'swarmlink credentials MISSION --out DIR'")
    ca = _load_cert(layout.ca_cert, "the swarm's CA certificate")
    _check_validity(layout.ca_cert, ca, now)
    ca_key = ca.public_key()
    if not isinstance(ca_key, ec.EllipticCurvePublicKey):
        raise CredentialError(f"{layout.ca_cert}: the CA's key must be ECDSA (as "
                              "'swarmlink credentials' makes it)")
    for identity in identities:
        cert_path, key_path = layout.cert(identity), layout.key(identity)
        cert = _load_cert(cert_path, f"{identity}'s certificate")
        _check_validity(cert_path, cert, now)
        if _common_name(cert) != identity:
            raise CredentialError(f"{cert_path}: the certificate's common name must be "
                                  f"{identity!r}; got {_common_name(cert)!r}")
        try:
            ca_key.verify(cert.signature, cert.tbs_certificate_bytes,
                          ec.ECDSA(cert.signature_hash_algorithm or hashes.SHA256()))
        except InvalidSignature:
            raise CredentialError(f"{cert_path}: the certificate is not signed by this swarm's CA "
                                  f"({layout.ca_cert}): it belongs to another swarm") from None
        data = _read(key_path, f"{identity}'s private key")
        mode = stat.S_IMODE(key_path.stat().st_mode)
        if mode & 0o077:
            raise CredentialError(f"{key_path}: a private key must be readable by its owner only "
                                  f"(mode 0600); it is {mode:04o}: chmod 600 {key_path}")
        try:
            key = serialization.load_pem_private_key(data, password=None)
        except (ValueError, TypeError):
            raise CredentialError(f"{key_path}: not an unencrypted PEM private key") from None
        if key.public_key().public_bytes(serialization.Encoding.DER,
                                         serialization.PublicFormat.SubjectPublicKeyInfo) != \
                cert.public_key().public_bytes(serialization.Encoding.DER,
                                               serialization.PublicFormat.SubjectPublicKeyInfo):
            raise CredentialError(f"{key_path}: the key does not match {cert_path}")
    return layout


def survey_credentials(
    root: str | os.PathLike[str],
    identities: Sequence[str],
    *,
    now: dt.datetime | None = None,
) -> tuple[CredentialLayout, tuple[str, ...], dt.datetime]:
    """Check the identities whose files are in ``root`` (``check_credentials``), and say which
    are not there: a ground station holds them all, a vehicle's companion computer only its own.

    Returns:
        The layout, the identities whose files are missing, and when the first certificate
        checked expires (UTC).

    Raises:
        CredentialError: the folder or the CA certificate is missing, or a file that is there
            breaks a rule.
    """
    now = now or dt.datetime.now(dt.timezone.utc)
    layout = check_credentials(root, (), now=now)
    present = [i for i in identities if layout.cert(i).exists() or layout.key(i).exists()]
    check_credentials(root, present, now=now)
    expiry = min(_load_cert(path, "certificate").not_valid_after_utc
                 for path in (layout.ca_cert, *(layout.cert(i) for i in present)))
    return layout, tuple(i for i in identities if i not in present), expiry
