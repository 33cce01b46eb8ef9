"""Secure mode: who is on the bus (identities) and what each may do (one table).

In secure mode (``--secure DIR`` or ``GRASP_SECURE_DIR``) every link is TLS with mutual
certificates (plain TCP is not listened on), every process also logs in with its own
user/password, and the router's access control denies by default. The certificates, keys
and passwords are made by ``grasp certs --out DIR``; the router's rules are generated from
``ROLES`` below, the same table the code uses for keys, and written to
``DIR/access_control.json5`` (docs/access_control.json5 is the default set, kept current by
a test).

A role's capabilities, as Zenoh access-control messages (router side; ingress = what the
process sends, egress = what the router delivers to it):
- ``serve``: declare queryables on, and reply from, these keys (and receive their queries);
- ``call``: send queries to these keys (and receive their replies);
- ``publish``: put on these keys; ``subscribe``: declare subscribers and receive puts;
- ``tokens``: declare liveliness tokens on these keys (only under the role's own service).
Every role may watch liveliness (presence) and ask any service's ``health``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from grasp_bus import keys

IDENTITIES = ("router", "sim", "detector", "angle", "planner", "operator")
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "zenoh", "router")
USRPWD_FILE = "usrpwd.txt"
ACL_FILE = "access_control.json5"
REVOKED_FILE = "revoked.txt"  # identities `grasp certs --revoke` removed: name, serial, when
ENV_SECURE = "GRASP_SECURE_DIR"
DEFAULT_SECURE_ENDPOINT = "tls/localhost:7447"
active_identity = ""  # set when this process opened a secure session (for error messages)


def res(service: str, *resources: str) -> list[str]:
    """The keys of ``resources`` of a service: its shared key and every instance's key."""
    out = []
    for r in resources:
        out += [
            keys.key(service, r),
            f"{keys.PREFIX}/{service}/{keys.INSTANCE}$*/{keys.VERSION}/{r}",
        ]
    return out


def space(service: str) -> list[str]:
    """Every key of a service (every version, every instance)."""
    return [f"{keys.PREFIX}/{service}/**"]


@dataclass(frozen=True)
class Role:
    """What one identity may do on the bus (see the module docstring)."""

    serve: list[str] = field(default_factory=list)
    call: list[str] = field(default_factory=list)
    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)


def _own(service: str) -> dict:
    return {
        "serve": space(service),
        "tokens": [keys.key(service, "alive/*"), keys.key(service, "stream/*")],
    }


def _taps(service: str) -> list[str]:
    """What a service publishes about its own queries (keys.TAPPED), for recordings."""
    return [keys.tap(service, r) for (s, r) in keys.TAPPED if s == service]


SIM_READS = ("robot", "state", "capture", "truth", "trace")

# The one table: the rules, the docs and the tests derive from it.
ROLES: dict[str, Role] = {
    "router": Role(**_own("router")),
    "sim": Role(
        **_own("sim"),
        publish=[keys.SIM_FRAME, keys.SIM_STATE, keys.SIM_AUDIT, *_taps("sim")],
        subscribe=[keys.SIM_HEARTBEAT],
    ),
    "detector": Role(
        **_own("detector"),
        publish=[keys.DETECTOR_DETECTIONS, *_taps("detector")],
        subscribe=[keys.SIM_FRAME],
    ),
    "angle": Role(**_own("angle"), publish=[keys.ANGLE_AUDIT, *_taps("angle")]),
    "planner": Role(
        **_own("planner"),
        # only the planner moves the arm (execute, gripper) and sends its heartbeats
        call=res("sim", *SIM_READS, "reset", "execute", "gripper", "stop")
        # and only the planner asks on the arm's detect lane (grasp_detector.lanes)
        + res("detector", "detect", "detect-priority")
        + res("angle", "estimate"),
        publish=[keys.PLANNER_PROGRESS, keys.SIM_HEARTBEAT, *_taps("planner")],
    ),
    "operator": Role(
        **_own("operator"),
        # picks, scenes, reads, acquisition, reload, and always stop (its emergency stop);
        # nothing else that moves the arm
        call=space("planner")
        + res("sim", *SIM_READS, "reset", "stop")
        + res("detector", "detect")
        + res("angle", "estimate", "reload", "weights")
        # and read the audits (only the sim and the angle service publish them)
        + res("sim", "audit")
        + res("angle", "audit"),
        # and record: every tap, the audits, and the heartbeats
        subscribe=[
            keys.SIM_FRAME,
            keys.SIM_STATE,
            keys.DETECTOR_DETECTIONS,
            keys.PLANNER_PROGRESS,
            keys.SIM_HEARTBEAT,
            keys.SIM_AUDIT,
            keys.ANGLE_AUDIT,
            keys.tap("*"),
        ],
    ),
}
EVERYONE = Role(
    call=[
        f"{keys.PREFIX}/*/{keys.VERSION}/{keys.HEALTH}",
        f"{keys.PREFIX}/*/*/{keys.VERSION}/{keys.HEALTH}",
    ],
)


def role_of(identity: str) -> str:
    """The role of an identity: its name, or the part before ``-`` (``detector-2``)."""
    if identity in ROLES:
        return identity
    base = identity.split("-", 1)[0]
    if (
        "-" in identity
        and base in ROLES
        and base != "router"
        and identity[len(base) + 1 :].isalnum()
    ):
        return base
    raise ValueError(
        f"identity {identity!r}: name it after a role ({', '.join(ROLES)}) or "
        "<role>-<letters/digits> (e.g. detector-2)"
    )


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rid,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": sorted(set(key_exprs)),
    }


def _rules_for(role: str, r: Role) -> list[dict]:
    """The allow rules of one role, by capability."""
    everyone = EVERYONE
    out = []
    call = r.call + everyone.call
    if r.serve:
        out.append(_rule(f"{role}-serve", ["declare_queryable", "reply"], ["ingress"], r.serve))
        out.append(_rule(f"{role}-serve-queries", ["query"], ["egress"], r.serve))
    if call:
        out.append(_rule(f"{role}-call", ["query"], ["ingress"], call))
        out.append(_rule(f"{role}-call-replies", ["reply"], ["egress"], call))
    if r.publish:
        out.append(_rule(f"{role}-publish", ["put"], ["ingress"], r.publish))
    if r.subscribe:
        out.append(_rule(f"{role}-subscribe", ["declare_subscriber"], ["ingress"], r.subscribe))
        out.append(_rule(f"{role}-subscribe-data", ["put"], ["egress"], r.subscribe))
    if r.tokens:
        out.append(_rule(f"{role}-tokens", ["liveliness_token"], ["ingress"], r.tokens))
    return out


def access_control(identities: list[str] | None = None) -> dict:
    """The router's ``access_control`` config: default deny, one subject per identity."""
    identities = list(identities or IDENTITIES)
    rules = [
        # presence: anyone may watch tokens and ask which exist
        _rule(
            "everyone-presence",
            ["declare_liveliness_subscriber", "liveliness_query"],
            ["ingress"],
            [f"{keys.PREFIX}/**"],
        ),
        _rule("everyone-presence-tokens", ["liveliness_token"], ["egress"], [f"{keys.PREFIX}/**"]),
        # declarations reaching a process only tell it where to send; what it may send is above
        _rule(
            "everyone-declarations",
            ["declare_subscriber", "declare_queryable"],
            ["egress"],
            [f"{keys.PREFIX}/**"],
        ),
    ]
    for role, r in ROLES.items():
        rules += _rules_for(role, r)
    subjects, policies = [], []
    by_role: dict[str, list[str]] = {}
    for ident in identities:
        by_role.setdefault(role_of(ident), []).append(ident)
        subjects.append({"id": ident, "cert_common_names": [ident], "usernames": [ident]})
    every = [s["id"] for s in subjects]
    policies.append({"id": "everyone", "rules": [r["id"] for r in rules[:3]], "subjects": every})
    for role, idents in by_role.items():
        policies.append(
            {
                "id": role,
                "rules": [r["id"] for r in rules if r["id"].startswith(f"{role}-")],
                "subjects": idents,
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def revoked_in(directory: Path) -> list[str]:
    """The identities removed from a secure directory with ``grasp certs --revoke``."""
    path = directory / REVOKED_FILE
    if not path.is_file():
        return []
    return [ln.split()[0] for ln in path.read_text().splitlines() if ln.strip()]


@dataclass(frozen=True)
class Credentials:
    """One identity's files in a secure directory."""

    directory: Path
    identity: str

    @property
    def ca(self) -> Path:
        """The CA certificate every process trusts."""
        return self.directory / "ca.pem"

    @property
    def cert(self) -> Path:
        """This identity's certificate (common name = the identity)."""
        return self.directory / f"{self.identity}.pem"

    @property
    def key(self) -> Path:
        """This identity's private key (0600)."""
        return self.directory / f"{self.identity}.key"

    def password(self) -> str:
        """The identity's password (first line of ``<identity>.password``)."""
        return (self.directory / f"{self.identity}.password").read_text().strip()

    def check(self) -> None:
        """Every file there and the key not readable by others, or a clear error."""
        for p in (self.ca, self.cert, self.key, self.directory / f"{self.identity}.password"):
            if not p.is_file() and self.identity in revoked_in(self.directory):
                raise PermissionError(
                    f"secure mode: identity {self.identity!r} was revoked "
                    f"({self.directory / REVOKED_FILE}); use another identity, or bring it "
                    f"back with `grasp certs --out {self.directory} --name {self.identity}`"
                )
            if not p.is_file():
                raise FileNotFoundError(
                    f"secure mode: {p} is missing (make the files with "
                    f"`grasp certs --out {self.directory}`)"
                )
        mode = self.key.stat().st_mode & 0o077
        if mode:
            raise PermissionError(f"secure mode: {self.key} is readable by others; chmod 600 it")


def secure_dir(explicit: str | None = None) -> Path | None:
    """The secure directory from the flag or ``GRASP_SECURE_DIR``; None for an open bus."""
    value = explicit or os.environ.get(ENV_SECURE, "").strip()
    return Path(value) if value else None


def apply(conf, creds: Credentials, router: bool) -> None:
    """Put TLS, mTLS, user/password (and, for the router, access control) into ``conf``."""
    creds.check()
    tls = {
        "root_ca_certificate": str(creds.ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    if router:
        tls |= {"listen_certificate": str(creds.cert), "listen_private_key": str(creds.key)}
    else:
        tls |= {"connect_certificate": str(creds.cert), "connect_private_key": str(creds.key)}
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    usrpwd = {"user": creds.identity, "password": creds.password()}
    if router:
        dictionary = creds.directory / USRPWD_FILE
        if not dictionary.is_file():  # zenoh reads it only at open: say so before
            raise FileNotFoundError(f"secure mode: the router's {dictionary} is missing")
        usrpwd["dictionary_file"] = str(dictionary)
        acl_path = creds.directory / ACL_FILE
        acl = json.loads(acl_path.read_text()) if acl_path.is_file() else access_control()
        conf.insert_json5("access_control", json.dumps(acl))
    conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    global active_identity
    active_identity = creds.identity


def main() -> int:
    """Print the default identities' access-control rules (docs/access_control.json5)."""
    print(json.dumps(access_control(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
