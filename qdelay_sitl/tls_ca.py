"""A throw-away certificate authority for testing mutual TLS on the Zenoh link (issue 13).

``make_test_ca(directory, names)`` writes ``ca.pem`` / ``ca.key`` and, for each name, ``<name>.pem`` /
``<name>.key``: a certificate with that common name (the ACL's ``cert_common_names`` match it to the
user of the same name), signed by the CA, valid for ``localhost`` / ``127.0.0.1`` / ``::1`` (what a
client on loopback checks the router's certificate against) plus any ``hosts`` given. Keys are ECDSA
P-256, written 0600. For tests and lab set-ups only: a real deployment gets its certificates from its
own PKI.

Uses the ``cryptography`` package (in the ``test`` extra; ``pip install cryptography``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from qdelay_sitl.zenoh_security import TlsFiles, write_secret


@dataclass(frozen=True)
class LabCa:
    directory: Path

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    def files(self, name: str) -> TlsFiles:
        """CA, certificate and key of ``name`` (as a ``TlsFiles`` for a router or a client)."""
        return TlsFiles(self.ca, self.directory / f"{name}.pem", self.directory / f"{name}.key")


def _import():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:  # pragma: no cover - depends on the environment
        raise SystemExit("making a test CA needs the cryptography package: pip install cryptography") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def make_test_ca(directory: str | Path, names: Sequence[str], hosts: Sequence[str] = (),
                 days: int = 7, ca_name: str = "qdelay-sitl test CA") -> LabCa:
    """Write a CA and one certificate per name into ``directory`` (see the module docstring)."""
    x509, hashes, serialization, ec, eku, oid = _import()
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(days=days)

    def pem_key(key) -> str:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption()).decode()

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(oid.COMMON_NAME, ca_name)])
    ca_cert = (
        x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject)
        .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(now).not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    (d / "ca.pem").write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    write_secret(d / "ca.key", pem_key(ca_key))
    alt: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                 x509.IPAddress(ipaddress.ip_address("::1"))]
    for h in hosts:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            alt.append(x509.DNSName(h))
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(oid.COMMON_NAME, name)]))
            .issuer_name(ca_subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.ExtendedKeyUsage([eku.SERVER_AUTH, eku.CLIENT_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        (d / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_secret(d / f"{name}.key", pem_key(key))
    return LabCa(d)
