"""A secured cell's certificates (``skillcell certs``): a certificate authority of the cell and,
signed by it, one certificate and key per identity (kernel, driver, recorder, each operator),
with the common names the cell's access control uses. Keys are ECDSA P-256, written 0600.

An existing CA in the directory is kept and signs the certificates not there yet, so a new
operator is added by naming them in ``bus.operators`` and running it again; delete the
directory to start anew.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from skillcell.errors import SkillcellError

HOSTS = ("localhost", "127.0.0.1")   # the names a certificate is valid for unless told
DAYS = 365


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    """``key`` as PEM, readable by its owner only from the moment it exists."""
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(path, 0o600)   # an existing file keeps its mode through O_CREAT


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _builder(subject: str, issuer: x509.Name, key: ec.EllipticCurvePrivateKey, days: int
             ) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(issuer)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days)))


def _authority(out: Path, cell: str, days: int
               ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The CA in ``out``: the one there, or a new one."""
    cert_path, key_path = out / "ca.pem", out / "ca.key"
    if cert_path.is_file() and key_path.is_file():
        try:
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        except ValueError as e:
            raise SkillcellError(f"not a readable CA certificate and key ({e})",
                                 path=out) from None
        return cert, key
    key = ec.generate_private_key(ec.SECP256R1())
    usage = x509.KeyUsage(digital_signature=False, content_commitment=False,
                          key_encipherment=False, data_encipherment=False, key_agreement=False,
                          key_cert_sign=True, crl_sign=True, encipher_only=False,
                          decipher_only=False)
    cert = (_builder(f"skillcell CA {cell}", _name(f"skillcell CA {cell}"), key, days)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .sign(key, hashes.SHA256()))
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return cert, key


def _alt_names(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def write_certs(out: Path, cell: str, identities: list[str], hosts: list[str] | None = None,
                days: int = DAYS) -> dict[str, list[Path]]:
    """Write the CA (if ``out`` has none) and a certificate and key for each of ``identities``
    (common names) not in ``out`` yet, valid at ``hosts`` (default ``HOSTS``) for ``days``.
    Returns ``{"written": [...], "kept": [...]}`` (the certificates)."""
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    ca_cert, ca_key = _authority(out, cell, days)
    done: dict[str, list[Path]] = {"written": [], "kept": []}
    for name in identities:
        cert_path, key_path = out / f"{name}.pem", out / f"{name}.key"
        if cert_path.is_file() and key_path.is_file():
            done["kept"].append(cert_path)
            continue
        key = ec.generate_private_key(ec.SECP256R1())
        uses = [ExtendedKeyUsageOID.SERVER_AUTH,   # listening
                ExtendedKeyUsageOID.CLIENT_AUTH]   # connecting
        cert = (_builder(name, ca_cert.subject, key, days)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(_alt_names(list(hosts or HOSTS)), critical=False)
                .add_extension(x509.ExtendedKeyUsage(uses), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_key(key_path, key)
        _write_cert(cert_path, cert)
        done["written"].append(cert_path)
    return done
