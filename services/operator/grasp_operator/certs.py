"""``grasp certs --out DIR``: a CA, and a certificate, key and password per bus identity.

What it writes (keys and passwords 0600, the directory 0700):
- ``ca.pem`` and ``ca.key`` (0600): the CA every process trusts, and its key, kept so that one
  identity can be re-issued or added later without touching the others. ``ca.key`` is only
  for this command: copy to a machine (or a container's volume) only ``ca.pem`` and the files
  of the identities it runs, never ``ca.key``;
- ``<name>.pem``, ``<name>.key``: each identity's certificate (common name = the identity,
  which the router's access control matches) and its EC P-256 private key;
- ``<name>.password``: the identity's password for Zenoh's user/password authentication;
- ``usrpwd.txt``: the router's user:password dictionary;
- ``access_control.json5``: the router's rules, generated from grasp_runtime.security;
- ``zenohd.json5`` (0600, it holds the router's password): the official router's whole config
  for docker-compose.secure.yml, with paths where compose mounts DIR (``/certs``);
- ``revoked.txt``: the identities removed with ``--revoke`` (name, certificate serial, when).

Safe to repeat: a rerun keeps the CA and every identity whose files are there and valid
(signed by this CA, key and certificate match, not near expiry, and the router's names cover
``--host``), and makes only what is missing. ``--rotate NAME`` re-issues one identity (new
key, certificate and password, same CA); ``--revoke NAME`` removes it (files, password, access
control subject); ``--new-ca`` makes a new CA and everything (the old "rerun"). The router
refuses the old credentials once it reloads: ``kill -HUP`` the project's router (grasp-stack's
``grasp-router``), restart the official one (``docker compose restart zenoh``).

Identities are grasp_runtime.security.IDENTITIES plus any ``--name`` given now or before (names
found in DIR are kept on a rerun; revoked ones stay out until named again). A name like
``detector-2`` gets the detector's role.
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


def revoked_in(out: Path) -> list[str]:
    """The identities ``--revoke`` removed from a directory (first column of revoked.txt)."""
    return security.revoked_in(out)


def _load(path: Path, kind: str):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    try:
        if kind == "cert":
            return x509.load_pem_x509_certificate(path.read_bytes())
        return serialization.load_pem_private_key(path.read_bytes(), None)
    except (OSError, ValueError, TypeError):
        return None


def _same_key(cert, key) -> bool:
    from cryptography.hazmat.primitives import serialization

    fmt = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    return cert.public_key().public_bytes(*fmt) == key.public_key().public_bytes(*fmt)


def _fresh(cert, days: int) -> bool:
    """Valid now, and not within a quarter of ``days`` (at most 30 days) of expiry."""
    now = dt.datetime.now(dt.UTC)
    margin = dt.timedelta(days=min(30.0, days / 4))
    return cert.not_valid_before_utc <= now and cert.not_valid_after_utc > now + margin


def _sans(cert) -> list[str]:
    from cryptography import x509

    try:
        ext = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [str(v) for v in ext.get_values_for_type(x509.DNSName)] + [
        str(v) for v in ext.get_values_for_type(x509.IPAddress)
    ]


def _load_ca(out: Path, days: int):
    """The kept CA (certificate, key), or None when it is missing, mismatched or expiring."""
    cert, key = _load(out / "ca.pem", "cert"), _load(out / "ca.key", "key")
    if cert is None or key is None or not _same_key(cert, key) or not _fresh(cert, days):
        return None
    return cert, key


def _valid(out: Path, name: str, ca, hosts: list[str] | None, days: int) -> bool:
    """Whether ``name``'s files are there, match, are signed by ``ca`` and are not expiring."""
    cert, key = _load(out / f"{name}.pem", "cert"), _load(out / f"{name}.key", "key")
    pw = out / f"{name}.password"
    if cert is None or key is None or not pw.is_file() or not pw.read_text().strip():
        return False
    try:
        cert.verify_directly_issued_by(ca)
    except Exception:  # InvalidSignature, or a key of another type: not this CA's
        return False
    if not _same_key(cert, key) or not _fresh(cert, days):
        return False
    # only the router's names are checked by a peer (verify_name_on_connect)
    return not (name == "router" and hosts and not set(hosts) <= set(_sans(cert)))


def _issue(out: Path, name: str, ca, hosts: list[str], days: int) -> None:
    """A new key, certificate (signed by ``ca``) and password for one identity."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    cert = _certificate(name, key, ca_cert.subject, ca_key, False, [name, *hosts], days)
    _write(out / f"{name}.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
    _write(out / f"{name}.key", _pem_key(key), 0o600)
    _write(out / f"{name}.password", secrets.token_urlsafe(24).encode() + b"\n", 0o600)


def _new_ca(out: Path, ca_name: str, days: int):
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    cert = _certificate(ca_name, key, _name(ca_name), key, True, [], max(days, 3650))
    _write(out / "ca.key", _pem_key(key), 0o600)
    _write(out / "ca.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return cert, key


def _revoke(out: Path, name: str) -> None:
    """Delete an identity's files and note it (and its certificate's serial) in revoked.txt."""
    cert = _load(out / f"{name}.pem", "cert")
    serial = f"{cert.serial_number:x}" if cert is not None else "-"
    for ext in ("pem", "key", "password"):
        (out / f"{name}.{ext}").unlink(missing_ok=True)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    path = out / security.REVOKED_FILE
    old = path.read_text() if path.is_file() else ""
    _write(path, (old + f"{name} {serial} {when}\n").encode(), 0o644)


def _unrevoke(out: Path, names: list[str]) -> None:
    path = out / security.REVOKED_FILE
    if path.is_file():
        keep = [ln for ln in path.read_text().splitlines() if ln.split()[0] not in names]
        _write(path, "".join(f"{ln}\n" for ln in keep).encode(), 0o644)


def _router_files(out: Path, identities: list[str], mounted_at: str) -> None:
    """usrpwd.txt, access_control.json5 and zenohd.json5 for exactly ``identities``."""
    pws = {n: security.Credentials(out, n).password() for n in identities}
    _write(
        out / security.USRPWD_FILE, "".join(f"{n}:{p}\n" for n, p in pws.items()).encode(), 0o600
    )
    acl = security.access_control(identities)
    _write(out / security.ACL_FILE, json.dumps(acl, indent=2).encode() + b"\n", 0o644)
    zenohd = zenohd_config(out, mounted_at)
    _write(out / ZENOHD_FILE, json.dumps(zenohd, indent=2).encode() + b"\n", 0o600)


def _wanted(out: Path, names: list[str], rotate: list[str], revoke: list[str]) -> list[str]:
    """Every identity the directory should hold after this run, each name checked."""
    for n in [*names, *rotate, *revoke]:
        security.role_of(n)  # raises ValueError naming the bad identity
    gone = set(revoked_in(out)) - set(names)
    wanted = [n for n in security.IDENTITIES if n not in gone]
    wanted += [n for n in [*names, *identities_in(out)] if n not in wanted and n not in gone]
    for n in rotate:
        if n not in wanted:
            raise ValueError(f"--rotate {n}: no such identity in {out} (add it with --name {n})")
        if n in revoke:
            raise ValueError(f"identity {n!r}: --rotate and --revoke at once")
    for n in revoke:  # checked before anything is deleted
        if n == "router":
            raise ValueError("identity 'router' cannot be revoked (rotate it: --rotate router)")
        if n in names:
            raise ValueError(f"identity {n!r}: --name and --revoke at once")
        if n not in identities_in(out):
            was = "was already revoked" if n in gone else "does not exist"
            raise ValueError(f"--revoke {n}: identity {n!r} {was} in {out}")
    return [n for n in wanted if n not in revoke]


def make_certs(
    out: Path,
    names: list[str] | None = None,
    hosts: list[str] | None = None,
    days: int = 365,
    ca_name: str = "zgrasp CA",
    mounted_at: str = "/certs",
    rotate: list[str] | None = None,
    revoke: list[str] | None = None,
    new_ca: bool = False,
) -> dict:
    """Make what ``out`` lacks, re-issue ``rotate``, remove ``revoke``; keep everything else.

    The result says what was made, kept, rotated and revoked, and how the router picks it up.
    """
    names, rotate, revoke = list(names or []), list(rotate or []), list(revoke or [])
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    wanted = _wanted(out, names, rotate, revoke)
    ca = None if new_ca else _load_ca(out, days)
    if ca is None and not new_ca and (rotate or revoke) and (out / "ca.pem").is_file():
        raise ValueError(
            f"{out}: no usable CA key (ca.key missing, made before it was kept, or expiring), "
            "which --rotate/--revoke need; --new-ca re-issues every identity instead"
        )
    for n in revoke:
        _revoke(out, n)
    _unrevoke(out, names)
    ca_state = "kept" if ca else "made"
    if ca is None:
        ca = _new_ca(out, ca_name, days)
    made, kept, rotated = [], [], []
    for n in wanted:
        old = _load(out / f"{n}.pem", "cert")
        if n not in rotate and _valid(out, n, ca[0], hosts, days):
            kept.append(n)
            continue
        own = [h for h in _sans(old) if h != n] if old is not None else []
        _issue(out, n, ca, hosts or own or list(security.DEFAULT_HOSTS), days)
        (rotated if n in rotate or old is not None else made).append(n)
    _router_files(out, wanted, mounted_at)
    changed = bool(rotated or revoke or (made and ca_state == "kept"))  # for a running router
    return {
        "out": str(out),
        "identities": wanted,
        "ca": ca_state,
        "made": made,
        "kept": kept,
        "rotated": rotated,
        "revoked": revoke,
        "valid_days": days,
        "reload": (
            "the router uses the new files once it reloads: `kill -HUP` grasp-router, or "
            "restart zenohd (`docker compose restart zenoh`)"
            if changed
            else ""
        ),
    }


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
    p.add_argument(
        "--rotate",
        action="append",
        default=[],
        metavar="NAME",
        help="re-issue this identity: new key, certificate and password, same CA (repeatable)",
    )
    p.add_argument(
        "--revoke",
        action="append",
        default=[],
        metavar="NAME",
        help="remove this identity: its files, password and access-control subject (repeatable)",
    )
    p.add_argument(
        "--new-ca", action="store_true", help="make a new CA and re-issue every identity"
    )


def cmd_certs(args: argparse.Namespace) -> dict:
    """Write the files; a bad identity name is a usage error."""
    if not 1 <= args.days <= 3650:
        raise UsageError(f"--days must be in 1..3650, got {args.days}")
    try:
        return make_certs(
            args.out,
            args.name,
            args.host,
            args.days,
            rotate=args.rotate,
            revoke=args.revoke,
            new_ca=args.new_ca,
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
