"""The swarm's credentials (swarmlink/security/credentials.py): what ``make_credentials`` writes
is what TLS needs, and ``check_credentials`` refuses every file a vehicle must not fly with,
naming the file and the rule."""

from __future__ import annotations

import datetime as dt
import os
import stat

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarmlink.security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialError,
    CredentialLayout,
    check_credentials,
    make_credentials,
)

IDS = ("r1", "r2", "r3")
ALL = (*IDS, ROUTER_IDENTITY, MONITOR_IDENTITY)


@pytest.fixture()
def creds(tmp_path):
    return make_credentials(tmp_path / "creds", "paper-fig3", IDS)


def cert_of(layout: CredentialLayout, identity: str) -> x509.Certificate:
    return x509.load_pem_x509_certificate(layout.cert(identity).read_bytes())


def test_every_identity_gets_a_certificate_of_this_swarms_ca_with_its_id_as_common_name(creds):
    ca = x509.load_pem_x509_certificate(creds.ca_cert.read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for identity in ALL:
        cert = cert_of(creds, identity)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == identity
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(usage)
        key = serialization.load_pem_private_key(creds.key(identity).read_bytes(), None)
        assert key.public_key() == cert.public_key()
    assert check_credentials(creds.root, ALL) == creds


def test_private_keys_and_their_folders_are_for_their_owner_only(creds):
    for path in (creds.ca_key, *(creds.key(i) for i in ALL)):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700, path.parent
    assert stat.S_IMODE(creds.ca_cert.stat().st_mode) == 0o644


def test_two_swarms_get_two_cas(tmp_path, creds):
    other = make_credentials(tmp_path / "other", "paper-fig3", IDS)
    assert creds.ca_cert.read_bytes() != other.ca_cert.read_bytes()


def test_a_missing_folder_or_file_is_named_with_what_to_do(tmp_path, creds):
    with pytest.raises(CredentialError, match=r"nowhere: the credentials folder does not exist; "
                                              r"make it with 'swarmlink credentials"):
        check_credentials(tmp_path / "nowhere", IDS)
    creds.key("r2").unlink()
    with pytest.raises(CredentialError, match=r"vehicles/r2/key\.pem: r2's private key is missing"):
        check_credentials(creds.root, IDS)
    with pytest.raises(CredentialError, match=r"vehicles/r9/cert\.pem: r9's certificate is missing"):
        check_credentials(creds.root, ("r9",))


def test_a_key_others_may_read_is_refused_with_the_fix(creds):
    os.chmod(creds.key("r1"), 0o644)
    with pytest.raises(CredentialError, match=r"r1/key\.pem: a private key must be readable by its "
                                              r"owner only \(mode 0600\); it is 0644: chmod 600"):
        check_credentials(creds.root, IDS)


def test_another_swarms_certificate_is_refused(tmp_path, creds):
    other = make_credentials(tmp_path / "other", "intruders", IDS)
    creds.cert("r2").write_bytes(other.cert("r2").read_bytes())
    creds.key("r2").write_bytes(other.key("r2").read_bytes())
    with pytest.raises(CredentialError, match=r"r2/cert\.pem: the certificate is not signed by this "
                                              r"swarm's CA .*another swarm"):
        check_credentials(creds.root, IDS)


def test_a_certificate_under_another_name_is_refused(creds):
    # r1's files copied into r2's place: r1 would speak as r2.
    creds.cert("r2").write_bytes(creds.cert("r1").read_bytes())
    with pytest.raises(CredentialError, match=r"r2/cert\.pem: the certificate's common name must be "
                                              r"'r2'; got 'r1'"):
        check_credentials(creds.root, IDS)


def test_a_key_that_is_not_the_certificates_is_refused(creds):
    creds.key("r2").write_bytes(creds.key("r1").read_bytes())
    with pytest.raises(CredentialError, match=r"r2/key\.pem: the key does not match .*r2/cert\.pem"):
        check_credentials(creds.root, IDS)


def test_expired_and_not_yet_valid_certificates_are_refused(tmp_path):
    made = dt.datetime(2025, 1, 1, tzinfo=dt.timezone.utc)
    old = make_credentials(tmp_path / "old", "paper-fig3", IDS, valid_days=30, now=made)
    with pytest.raises(CredentialError, match=r"ca\.pem: the certificate expired on 2025-01-31"):
        check_credentials(old.root, IDS, now=made + dt.timedelta(days=31))
    assert check_credentials(old.root, IDS, now=made + dt.timedelta(days=29)) == old
    with pytest.raises(CredentialError, match=r"not valid before 2024-12-31 23:55 UTC"):
        check_credentials(old.root, IDS, now=made - dt.timedelta(hours=1))


def test_garbage_in_place_of_a_certificate_or_key_is_named(creds):
    creds.cert("r3").write_text("not a certificate\n")
    with pytest.raises(CredentialError, match=r"r3/cert\.pem: r3's certificate is not a PEM X\.509 "
                                              r"certificate"):
        check_credentials(creds.root, IDS)


def test_the_credentials_command_makes_them_for_the_missions_vehicles_and_never_overwrites(tmp_path, capsys):
    from pathlib import Path

    from swarmlink.cli import main
    from swarmlink.mission import load_mission

    mission = Path(__file__).resolve().parents[2] / "missions" / "crossing-3d.yaml"
    out = tmp_path / "creds"
    assert main(["credentials", str(mission), "--out", str(out), "--valid-days", "2"]) == 0
    ids = load_mission(mission).ids
    layout = check_credentials(out, (*ids, ROUTER_IDENTITY, MONITOR_IDENTITY))
    cert = cert_of(layout, ids[0])
    assert cert.not_valid_after_utc - cert.not_valid_before_utc == dt.timedelta(days=2, minutes=5)
    assert "keep it here, never on a vehicle" in capsys.readouterr().out
    before = layout.ca_cert.read_bytes()
    assert main(["credentials", str(mission), "--out", str(out)]) == 2
    assert "credentials are already there" in capsys.readouterr().err
    assert layout.ca_cert.read_bytes() == before
    assert main(["credentials", str(mission), "--out", str(out), "--force"]) == 0
    assert layout.ca_cert.read_bytes() != before
    assert main(["credentials", str(mission), "--out", str(tmp_path / "x"), "--valid-days", "0"]) == 2
