"""The compose init (``grasp-certs``): certificates on first start, one volume per identity.

``docker compose up`` runs this once before everything else (as root, in the operator image):
- ``MASTER`` (the init's own volume, mounted by no other service) holds the whole set that
  ``grasp certs`` makes; it is made when it is missing or incomplete and kept otherwise, so
  every later ``up`` or ``run`` reuses the same CA and keys (safe to repeat);
- each ``VOLUMES/<identity>`` (one named volume per identity, which only that identity's
  container mounts, read-only, at /certs) gets exactly the CA and that identity's
  certificate, key and password (the router also its user/password dictionary, access
  control and zenohd config), owned by the images' user and mode 0400; anything else found
  there is removed. A container therefore cannot read another identity's key.
``--open`` (docker-compose.open.yml) makes nothing and prints the open bus's warning.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sys
from pathlib import Path

from grasp_operator.certs import ZENOHD_FILE, make_certs
from grasp_runtime import security

UID = 10001  # the images' user (docker/base.Dockerfile)
ROUTER_EXTRA = (security.USRPWD_FILE, security.ACL_FILE, ZENOHD_FILE)
REACH = "docker compose run --rm grasp-operator status"
OPEN_WARNING = (
    "grasp-certs: OPEN bus (docker-compose.open.yml): no TLS, no authentication, no access "
    "control; anyone who reaches the router can move the arm (development only)"
)


def files_of(identity: str) -> list[str]:
    """What an identity's volume holds: the CA, its certificate, key and password."""
    own = ["ca.pem", f"{identity}.pem", f"{identity}.key", f"{identity}.password"]
    return own + list(ROUTER_EXTRA) if identity == "router" else own


def complete(master: Path, identities: list[str]) -> bool:
    """Whether the master set holds every file each identity's volume needs."""
    return all((master / f).is_file() for n in identities for f in files_of(n))


def _copy(src: Path, dst: Path, uid: int) -> bool:
    """Copy one file as 0400 owned by ``uid`` (atomic); True if it changed."""
    data = src.read_bytes()
    same = dst.is_file() and dst.read_bytes() == data
    if not same:
        tmp = dst.with_name(f".{dst.name}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o400)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, dst)
    os.chown(dst, uid, uid)
    os.chmod(dst, 0o400)
    return not same


def distribute(master: Path, volume: Path, identity: str, uid: int) -> int:
    """Make ``volume`` hold exactly the identity's files; the number of files changed."""
    wanted = files_of(identity)
    changed = 0
    os.chmod(volume, 0o700)  # writable while it is filled (a rerun as the owner, too)
    for extra in volume.iterdir():
        if extra.name not in wanted:  # least privilege: nothing else stays
            shutil.rmtree(extra) if extra.is_dir() else extra.unlink()
            changed += 1
    for name in wanted:
        changed += _copy(master / name, volume / name, uid)
    os.chown(volume, uid, uid)
    os.chmod(volume, 0o500)
    return changed


def run(master: Path, volumes: Path, uid: int = UID) -> dict:
    """Make the set if needed, then fill every identity's volume from it."""
    identities = sorted(p.name for p in volumes.iterdir() if p.is_dir())
    if not identities:
        raise SystemExit(f"grasp-certs: no identity volumes under {volumes}")
    for n in identities:
        security.role_of(n)  # a volume named after no role is a mistake in the compose file
    ca_before = _ca_sha256(master)
    made = not complete(master, identities)
    if made:  # grasp certs keeps the CA (its key is kept) and makes only what is missing
        make_certs(master, [n for n in identities if n not in security.IDENTITIES])
    changed = {n: distribute(master, volumes / n, n, uid) for n in identities}
    ca = _ca_sha256(master)
    return {
        "made": made,
        "new_ca": ca != ca_before,
        "identities": identities,
        "changed": changed,
        "ca_sha256": ca,
    }


def _ca_sha256(master: Path) -> str:
    """The CA certificate's sha256 (16 hex), "" where there is none yet."""
    ca = master / "ca.pem"
    return hashlib.sha256(ca.read_bytes()).hexdigest()[:16] if ca.is_file() else ""


def main(argv: list[str] | None = None) -> int:
    """Run the init; print what it did and how to reach the bus as the operator."""
    p = argparse.ArgumentParser(prog="grasp-certs", description=__doc__.split("\n\n")[0])
    p.add_argument("--master", type=Path, default=Path("/certs"), help="the whole set")
    p.add_argument("--volumes", type=Path, default=Path("/identities"), help="one dir each")
    p.add_argument("--uid", type=int, default=UID, help=f"owner of the files (default {UID})")
    p.add_argument("--open", action="store_true", help="make nothing: the open override")
    args = p.parse_args(argv)
    if args.open:
        print(OPEN_WARNING, file=sys.stderr)
        return 0
    r = run(args.master, args.volumes, args.uid)
    what = (
        "made a new CA and"
        if r["new_ca"]
        else "kept the CA, made the missing files, and filled"
        if r["made"]
        else "kept the CA and"
    )
    print(
        f"grasp-certs: {what} {len(r['identities'])} identities "
        f"({', '.join(r['identities'])}; CA sha256 {r['ca_sha256']}); each container reads "
        "only its own. The router speaks TLS only, with mTLS, passwords and default-deny "
        f"access control. As the operator: {REACH}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
