"""Certificates for the guarded bus: one CA per mission, one certificate and key per identity.

`make_certificates(out_dir, names)` writes, in ``out_dir``:

    ca.pem, ca.key        the mission's certificate authority (made once, reused after)
    NAME.pem, NAME.key    one per name: CN = NAME, signed by the CA

Keys are ECDSA P-256, PKCS#8 PEM, unencrypted (Zenoh reads them as they are), written with
mode 0600; ``out_dir`` is made with mode 0700. A certificate is valid for both ends of a link
(server and client authentication, as a peer both accepts and opens links). Its subject
alternative names are NAME, the name's own hosts and ``hosts`` (every certificate): a session
that connects to tls/HOST:PORT checks the listener's certificate names HOST
(`verify_name = true`). Existing files are never overwritten: the CA is reused to sign new
names, and a name that already has files is refused.
"""

from __future__ import annotations

import datetime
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

#: Names are common names and file names at once.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
CA_DAYS = 3650
_BACKDATE = datetime.timedelta(minutes=5)  # clocks a little behind still accept a new certificate


@dataclass(frozen=True)
class Identity:
    """One certificate to make: its common name and its own hosts (DNS names or addresses)."""

    name: str
    hosts: tuple[str, ...] = ()

    @classmethod
    def parse(cls, text: str) -> Identity:
        """``NAME`` or ``NAME=HOST[,HOST...]``; ValueError if malformed."""
        name, _, hosts = text.partition("=")
        if not NAME_RE.match(name) or name == "ca":
            raise ValueError(f"{name!r}: a name is letters, digits, '.', '_', '-' (not 'ca')")
        return cls(name, tuple(h for h in hosts.split(",") if h))


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True, content_commitment=False, key_encipherment=False,
        data_encipherment=False, key_agreement=False, key_cert_sign=ca, crl_sign=ca,
        encipher_only=False, decipher_only=False,
    )  # fmt: skip


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )  # fmt: skip


def _pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _ca(out_dir: Path, now: datetime.datetime, written: list[Path]):
    cert_path, key_path = out_dir / "ca.pem", out_dir / "ca.key"
    if cert_path.exists() or key_path.exists():
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{key_path}: not an ECDSA key")
        return cert, key
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{out_dir.name} bus CA")])
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(now + datetime.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write(key_path, _pem_key(key), 0o600)
    _write(cert_path, _pem(cert), 0o644)
    written += [cert_path, key_path]
    return cert, key


def make_certificates(
    out_dir: Path,
    identities: Sequence[Identity],
    hosts: Sequence[str] = LOOPBACK_HOSTS,
    days: int = 365,
) -> list[Path]:
    """Make the CA (unless ``out_dir`` has one) and one certificate and key per identity,
    valid ``days`` days; returns the files written. FileExistsError if a name has files."""
    if days < 1:
        raise ValueError(f"days must be ≥ 1, got {days}")
    names = [i.name for i in identities]
    if len(set(names)) != len(names):
        raise ValueError(f"a name is given twice: {names}")
    out_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    for name in names:
        for suffix in (".pem", ".key"):
            if (out_dir / f"{name}{suffix}").exists():
                raise FileExistsError(f"{out_dir / name}{suffix} exists: remove it to re-issue")
    now = datetime.datetime.now(datetime.UTC)
    written: list[Path] = []
    ca_cert, ca_key = _ca(out_dir, now, written)
    for identity in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        sans = list(dict.fromkeys((identity.name, *identity.hosts, *hosts)))
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity.name)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE)
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(ca=False), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName([_san(h) for h in sans]), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        key_path, cert_path = out_dir / f"{identity.name}.key", out_dir / f"{identity.name}.pem"
        _write(key_path, _pem_key(key), 0o600)
        _write(cert_path, _pem(cert), 0o644)
        written += [cert_path, key_path]
    return written
