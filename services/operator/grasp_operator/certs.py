"""``grasp certs --out DIR``: a CA, and a certificate, key and password per bus identity.

What it writes (keys and passwords 0600, the directory 0700):
- ``ca.pem``: the CA certificate every process trusts (the CA's key is not kept: running the
  command again makes a new CA and new certificates, which is how keys are rotated);
- ``<name>.pem``, ``<name>.key``: each identity's certificate (common name = the identity,
  which the router's access control matches) and its EC P-256 private key;
- ``<name>.password``: the identity's password for Zenoh's user/password authentication;
- ``usrpwd.txt``: the router's user:password dictionary;
- ``access_control.json5``: the router's rules, generated from grasp_runtime.security;
- ``zenohd.json5`` (0600, it holds the router's password): the official router's whole config
  for docker-compose.secure.yml, with paths where compose mounts DIR (``/certs``).

Identities are grasp_runtime.security.IDENTITIES plus any ``--name`` given now or before (names
found in DIR are kept on a rerun). A name like ``detector-2`` gets the detector's role.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import secrets
from pathlib import Path

from grasp_bus import limits
from grasp_operator.status import UsageError
from grasp_runtime import config, security

ZENOHD_FILE = "zenohd.json5"  # the official router's config for secure compose


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` so the file never exists with a wider mode than ``mode``."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _certificate(cn: str, key, issuer, issuer_key, ca: bool, hosts: list[str], days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    now = dt.datetime.now(dt.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if ca:
        b = b.add_extension(
            x509.KeyUsage(True, False, False, False, False, True, True, False, False), True
        )
    else:
        sans: list[x509.GeneralName] = []
        for h in hosts:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                sans.append(x509.DNSName(h))
        b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        b = b.add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
    return b.sign(issuer_key, hashes.SHA256())


def zenohd_config(directory: Path, mounted_at: str, listen: str = "tls/0.0.0.0:7447") -> dict:
    """The official router's (zenohd's) whole config for secure compose.

    Paths point where compose mounts the directory (``mounted_at``); everything else is what
    grasp_ops.router sets: TLS only with mTLS, user/password, default-deny access control,
    the per-key size filters, the 3 s lease and no shared memory.
    """
    at = mounted_at.rstrip("/")
    acl_path = directory / security.ACL_FILE
    acl = json.loads(acl_path.read_text()) if acl_path.is_file() else security.access_control()
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{at}/ca.pem",
                    "listen_certificate": f"{at}/router.pem",
                    "listen_private_key": f"{at}/router.key",
                    "enable_mtls": True,
                },
                "tx": {"lease": config.LEASE_MS, "keep_alive": config.KEEP_ALIVE},
                "rx": {"max_message_size": limits.ROUTER_MAX_MESSAGE},
            },
            "auth": {
                "usrpwd": {
                    "user": "router",
                    "password": security.Credentials(directory, "router").password(),
                    "dictionary_file": f"{at}/{security.USRPWD_FILE}",
                }
            },
            "shared_memory": {"enabled": False},
        },
        "access_control": acl,
        "low_pass_filter": limits.router_filters(),
    }


def identities_in(out: Path) -> list[str]:
    """The identities a directory already holds certificates for (besides the CA)."""
    return sorted(p.stem for p in out.glob("*.pem") if p.stem != "ca")


def make_certs(
    out: Path,
    names: list[str] | None = None,
    hosts: list[str] | None = None,
    days: int = 365,
    ca_name: str = "zgrasp CA",
    mounted_at: str = "/certs",
) -> dict:
    """Write a fresh CA and every identity's certificate, key and password into ``out``."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    wanted = list(security.IDENTITIES) + [n for n in names or [] if n not in security.IDENTITIES]
    wanted += [n for n in identities_in(out) if n not in wanted]
    for n in wanted:
        security.role_of(n)  # raises ValueError naming the bad identity
    hosts = hosts or list(security.DEFAULT_HOSTS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = _certificate(ca_name, ca_key, _name(ca_name), ca_key, True, [], days)
    _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), 0o644)
    passwords = {}
    for n in wanted:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _certificate(n, key, ca.subject, ca_key, False, [n, *hosts], days)
        _write(out / f"{n}.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
        _write(out / f"{n}.key", _pem_key(key), 0o600)
        passwords[n] = secrets.token_urlsafe(24)
        _write(out / f"{n}.password", passwords[n].encode() + b"\n", 0o600)
    dictionary = "".join(f"{n}:{pw}\n" for n, pw in passwords.items())
    _write(out / security.USRPWD_FILE, dictionary.encode(), 0o600)
    acl = security.access_control(wanted)
    _write(out / security.ACL_FILE, json.dumps(acl, indent=2).encode() + b"\n", 0o644)
    zenohd = zenohd_config(out, mounted_at)
    _write(out / ZENOHD_FILE, json.dumps(zenohd, indent=2).encode() + b"\n", 0o600)
    return {"out": str(out), "identities": wanted, "hosts": hosts, "valid_days": days}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``certs`` subcommand."""
    p = sub.add_parser(
        "certs",
        help="make a CA and a certificate, key and password per bus identity (secure mode)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, type=Path, help="directory to write (made 0700)")
    p.add_argument(
        "--name",
        action="append",
        default=[],
        help="another identity (repeatable), e.g. detector-2 or console",
    )
    p.add_argument(
        "--host",
        action="append",
        default=None,
        help=f"a host name or IP the router is reached by (default {', '.join(security.DEFAULT_HOSTS)})",
    )
    p.add_argument("--days", type=int, default=365, help="validity in days (default 365)")


def cmd_certs(args: argparse.Namespace) -> dict:
    """Write the files; a bad identity name is a usage error."""
    if not 1 <= args.days <= 3650:
        raise UsageError(f"--days must be in 1..3650, got {args.days}")
    try:
        return make_certs(args.out, args.name, args.host, args.days)
    except ValueError as err:
        raise UsageError(str(err)) from None
