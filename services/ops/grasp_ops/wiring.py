"""The wiring table: every zgrasp process, how it runs, in which image, on what it depends.

One table for both ways of running the stack: grasp-stack starts the ``stack`` rows in this
order with ``python -m <module>``; docker-compose.yml runs the same rows as containers. The
compose file stays hand-written (it carries comments, profiles and overrides people edit) and
is *checked* against this table: ``python -m grasp_ops.wiring`` (and services/ops/tests)
fails when its images, Dockerfiles, dependencies, ENTRYPOINTs, HEALTHCHECKs or console
scripts drift from it. The bus names themselves are the contract's (grasp_bus.keys.SERVICES).

It also checks that compose is secure by default with least privilege: every row's container
waits for the one-shot ``grasp-certs`` init, talks TLS with ``GRASP_SECURE_DIR=/certs`` and
mounts exactly one certificate volume, its own identity's (``certs-<name>``, read-only);
only the init mounts them all; docker-compose.open.yml turns every one of them open.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from grasp_bus import keys
from grasp_runtime import security

ROUTER_COMPOSE = "zenoh"  # the router's compose service (other rows depend on it by this name)
INIT = "grasp-certs"  # the one-shot init that makes the certificates (grasp_operator.certs_init)
INIT_DONE = {"condition": "service_completed_successfully"}
MASTER_VOLUME = "certs"  # the whole set: the init's own volume, nobody else's


@dataclass(frozen=True)
class Wire:
    """One process of the stack."""

    name: str  # its name on the bus (grasp/<name>/...) and in grasp-stack --services
    module: str  # what grasp-stack runs (python -m), and its console script's target
    script: str  # the console script: the image's ENTRYPOINT
    package: str  # the folder of its pyproject.toml (which declares ``script``)
    compose: str  # its service in docker-compose.yml
    image: str  # the image compose runs
    dockerfile: str  # the Dockerfile that builds it ("" for an upstream image)
    depends_on: tuple[str, ...] = ("router",)  # rows (names) it needs up first
    healthcheck: bool = True  # the image's HEALTHCHECK is grasp_ops.healthcheck <name>
    stack: bool = True  # grasp-stack starts it (the operator is a CLI, run on demand)
    variants: tuple[str, ...] = ()  # more compose services of the same image (profiles)


def _svc(name: str, **kw: object) -> Wire:
    return Wire(
        name=name,
        module=f"grasp_{name}.main",
        script=f"grasp-{name}",
        package=f"services/{name}",
        compose=f"grasp-{name}",
        image=f"zgrasp/grasp-{name}:0.1.0",
        dockerfile=f"services/{name}/Dockerfile",
        **kw,  # type: ignore[arg-type]
    )


ROUTER = Wire(
    name="router",
    module="grasp_ops.router",
    script="grasp-router",
    package="services/ops",
    compose=ROUTER_COMPOSE,
    image="eclipse/zenoh:1.10.2",  # docker-compose.local.yml swaps in docker/router.Dockerfile
    dockerfile="",
    depends_on=(),
    healthcheck=False,  # zenohd has none (the project's router image has one)
    stack=False,  # grasp-stack starts it first, on its own terms
)
# In start order.
WIRING: tuple[Wire, ...] = (
    ROUTER,
    _svc("sim"),
    _svc("detector", variants=("grasp-detector-classic",)),
    _svc("angle"),
    _svc("planner"),
    Wire(
        name="operator",
        module="grasp_operator.cli",
        script="grasp",
        package="services/operator",
        compose="grasp-operator",
        image="zgrasp/grasp-operator:0.1.0",
        dockerfile="services/operator/Dockerfile",
        healthcheck=False,
        stack=False,
    ),
)
BUILD_ONLY = {"grasp-base": "docker/base.Dockerfile"}  # compose services that only build
STACK_MODULES: dict[str, str] = {w.name: w.module for w in WIRING if w.stack}


def wire(name: str) -> Wire:
    """The row of that name."""
    return next(w for w in WIRING if w.name == name)


def certs_volume(identity: str) -> str:
    """The named volume that holds one identity's files (mounted by its containers only)."""
    return f"{MASTER_VOLUME}-{identity}"


# --- the minimal YAML reader (PyYAML is not a dependency) ---------------------------------


def _strip_comment(line: str) -> str:
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i].rstrip()
    return line.rstrip()


def _split_top(text: str) -> list[str]:
    parts, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(cur.strip())
            cur = ""
            continue
        cur += ch
    return [p for p in [*parts, cur.strip()] if p]


def _flow(text: str, anchors: dict[str, object]) -> object:
    text = text.strip()
    if text.startswith("*"):
        return anchors[text[1:]]
    if text.startswith("[") and text.endswith("]"):
        return [_flow(p, anchors) for p in _split_top(text[1:-1])]
    if text.startswith("{") and text.endswith("}"):
        pairs = (p.partition(":") for p in _split_top(text[1:-1]))
        return {k.strip(): _flow(v, anchors) for k, _, v in pairs}
    if text.startswith('"'):
        return json.loads(text)
    if text.startswith("'"):
        return text[1:-1].replace("''", "'")
    return text


def parse_compose(text: str) -> dict:
    """Read a compose file: the subset of YAML ours use (PyYAML is not a dependency).

    Block and flow maps, block and flow lists of scalars, anchors (``&a``), aliases (``*a``) and merges
    (``<<: *a``); anything else is a ValueError naming the line, so the check never passes on
    a file it misread.
    """
    lines = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw)
        if line.strip():
            lines.append((n, len(line) - len(line.lstrip(" ")), line.strip()))
    anchors: dict[str, object] = {}

    def items(i: int, indent: int) -> tuple[list, int]:
        out = []
        while i < len(lines) and lines[i][1] == indent and lines[i][2].startswith("- "):
            item = lines[i][2][2:].strip()
            if item[:1] not in "\"'[{" and (": " in item or item.endswith(":")):
                raise ValueError(f"line {lines[i][0]}: unsupported YAML (a map in a list)")
            out.append(_flow(item, anchors))
            i += 1
        return out, i

    def block(i: int, indent: int) -> tuple[dict, int]:
        explicit: dict = {}
        merged: dict = {}
        while i < len(lines) and lines[i][1] == indent:
            n, _, content = lines[i]
            key, colon, rest = content.partition(":")
            if not colon or content.startswith("- "):
                raise ValueError(f"line {n}: unsupported YAML {content!r}")
            rest, anchor, i = rest.strip(), None, i + 1
            if rest.startswith("&"):
                anchor, _, rest = rest[1:].partition(" ")
            if rest:
                val = _flow(rest, anchors)
            elif i < len(lines) and lines[i][1] > indent and lines[i][2].startswith("- "):
                val, i = items(i, lines[i][1])
            elif i < len(lines) and lines[i][1] > indent:
                val, i = block(i, lines[i][1])
            else:
                val = None
            if anchor:
                anchors[anchor] = val
            if key == "<<":
                merged.update(val)  # type: ignore[arg-type]
            else:
                explicit[key.strip()] = val
        if i < len(lines) and lines[i][1] > indent:
            raise ValueError(f"line {lines[i][0]}: unexpected indentation")
        return {**merged, **explicit}, i

    doc, _ = block(0, 0) if lines else ({}, 0)
    return doc


# --- the check --------------------------------------------------------------------------


def _dockerfile(path: Path) -> tuple[list[str] | None, list[str] | None]:
    """(ENTRYPOINT, HEALTHCHECK's CMD) of a Dockerfile, each None if it has none."""
    text = re.sub(r"\\\n", " ", path.read_text())
    entry = re.search(r"^ENTRYPOINT\s+(\[.*\])\s*$", text, re.M)
    health = re.search(r"^HEALTHCHECK\s.*?CMD\s+(\[.*\])\s*$", text, re.M)
    return (
        json.loads(entry.group(1)) if entry else None,
        json.loads(health.group(1)) if health else None,
    )


def _check_image(w: Wire, root: Path) -> list[str]:
    bad = []
    entry, health = _dockerfile(root / w.dockerfile)
    if entry != [w.script]:
        bad.append(f"{w.dockerfile}: ENTRYPOINT {entry}, the table says [{w.script!r}]")
    want = ["python", "-m", "grasp_ops.healthcheck", w.name] if w.healthcheck else None
    if health != want:
        bad.append(f"{w.dockerfile}: HEALTHCHECK CMD {health}, the table says {want}")
    return bad


def _check_wire(w: Wire, services: dict, root: Path) -> list[str]:
    bad = []
    scripts = tomllib.loads((root / w.package / "pyproject.toml").read_text())["project"]
    target = scripts.get("scripts", {}).get(w.script)
    if target != f"{w.module}:main":
        bad.append(f"{w.package}/pyproject.toml: {w.script} = {target!r}, not {w.module}:main")
    for compose in (w.compose, *w.variants):
        svc = services.get(compose)
        if svc is None:
            bad.append(f"docker-compose.yml: no service {compose} ({w.name} in the table)")
            continue
        if svc.get("image") != w.image:
            bad.append(f"docker-compose.yml {compose}: image {svc.get('image')}, not {w.image}")
        built = (svc.get("build") or {}).get("dockerfile", "")
        if built != w.dockerfile:
            bad.append(f"docker-compose.yml {compose}: dockerfile {built!r}, not {w.dockerfile!r}")
        deps = svc.get("depends_on") or []
        want = sorted([wire(d).compose for d in w.depends_on] + [INIT])
        if sorted(deps) != want:
            bad.append(
                f"docker-compose.yml {compose}: depends_on {sorted(deps)}, the table says {want}"
            )
        elif not isinstance(deps, dict) or deps[INIT] != INIT_DONE:
            bad.append(f"docker-compose.yml {compose}: depends_on {INIT} without {INIT_DONE}")
        bad += _check_secure(w, compose, svc)
    if w.dockerfile:
        bad += _check_image(w, root)
    return bad


def _check_secure(w: Wire, compose: str, svc: dict) -> list[str]:
    """Secure by default, least privilege: TLS, /certs, and only its own identity's volume."""
    bad = []
    env = svc.get("environment") or {}
    if env.get("GRASP_SECURE_DIR") != "/certs":
        bad.append(f"docker-compose.yml {compose}: GRASP_SECURE_DIR is not /certs (open bus)")
    if not str(env.get("GRASP_ZENOH_CONNECT", "")).startswith("tls/"):
        bad.append(f"docker-compose.yml {compose}: GRASP_ZENOH_CONNECT is not tls/...")
    certs = [v for v in svc.get("volumes") or [] if v.startswith(MASTER_VOLUME)]
    want = [f"{certs_volume(w.name)}:/certs:ro"]
    if certs != want:
        bad.append(f"docker-compose.yml {compose}: certificate volumes {certs}, not {want}")
    return bad


def _check_init(services: dict, top_volumes: dict) -> list[str]:
    """The init: the operator image, every identity's volume, each declared once."""
    init, op = services.get(INIT) or {}, wire("operator")
    if not init:
        return [f"docker-compose.yml: no service {INIT} (certificates on first start)"]
    bad = []
    if init.get("image") != op.image:
        bad.append(f"docker-compose.yml {INIT}: image {init.get('image')}, not {op.image}")
    want = {f"{MASTER_VOLUME}:/certs"} | {
        f"{certs_volume(w.name)}:/identities/{w.name}" for w in WIRING
    }
    if set(init.get("volumes") or []) != want:
        bad.append(f"docker-compose.yml {INIT}: volumes {init.get('volumes')}, not {sorted(want)}")
    names = {MASTER_VOLUME} | {certs_volume(w.name) for w in WIRING}
    if not names <= set(top_volumes):
        bad.append(f"docker-compose.yml: volumes {sorted(names - set(top_volumes))} undeclared")
    if {w.name for w in WIRING} != set(security.IDENTITIES):
        bad.append(f"grasp_runtime.security.IDENTITIES {security.IDENTITIES} vs the table")
    return bad


def _check_open(root: Path, services: dict) -> list[str]:
    """docker-compose.open.yml: the open bus by name, for every service that is secure."""
    name = "docker-compose.open.yml"
    opened = parse_compose((root / name).read_text()).get("services") or {}
    bad = []
    if (opened.get(INIT) or {}).get("command") != ["--open"]:
        bad.append(f"{name}: {INIT} does not run --open (it would make certificates)")
    for s, svc in services.items():
        if "GRASP_SECURE_DIR" not in (svc.get("environment") or {}):
            continue
        env = (opened.get(s) or {}).get("environment") or {}
        if env.get("GRASP_SECURE_DIR") != "" or not env.get("GRASP_ZENOH_CONNECT", "").startswith(
            "tcp/"
        ):
            bad.append(f"{name}: {s} stays secure (GRASP_SECURE_DIR '' and tcp/ connect)")
    return bad


def drift(root: Path) -> list[str]:
    """Every way docker-compose.yml, the Dockerfiles and pyprojects differ from WIRING."""
    bad = []
    names = tuple(w.name for w in WIRING if w is not ROUTER)
    if names != keys.SERVICES or tuple(STACK_MODULES) != keys.NEEDED:
        bad.append(f"grasp_bus.keys: SERVICES {keys.SERVICES} / NEEDED {keys.NEEDED} vs {names}")
    doc = parse_compose((root / "docker-compose.yml").read_text())
    services = doc.get("services") or {}
    known = {c for w in WIRING for c in (w.compose, *w.variants)} | set(BUILD_ONLY) | {INIT}
    bad += [
        f"docker-compose.yml: service {s} is not in the table" for s in services if s not in known
    ]
    for w in WIRING:
        bad += _check_wire(w, services, root)
    for name, dockerfile in BUILD_ONLY.items():
        built = ((services.get(name) or {}).get("build") or {}).get("dockerfile")
        if built != dockerfile:
            bad.append(f"docker-compose.yml {name}: dockerfile {built!r}, not {dockerfile!r}")
    bad += _check_init(services, doc.get("volumes") or {})
    bad += _check_open(root, services)
    for override in ("docker-compose.open.yml", "docker-compose.local.yml"):
        named = parse_compose((root / override).read_text()).get("services") or {}
        bad += [f"{override}: service {s} is not in the table" for s in named if s not in known]
    local = parse_compose((root / "docker-compose.local.yml").read_text())["services"]
    router = (local.get(ROUTER_COMPOSE) or {}).get("build", {}).get("dockerfile")
    cmd = " ".join((local.get(ROUTER_COMPOSE) or {}).get("command") or [])
    if "--secure /certs" not in cmd or "tls/" not in cmd:
        bad.append(f"docker-compose.local.yml: the router's command {cmd!r} is not secure")
    if router != "docker/router.Dockerfile":
        bad.append(f"docker-compose.local.yml: the router is built from {router!r}")
    else:
        bad += _check_image(
            Wire(**{**ROUTER.__dict__, "dockerfile": router, "healthcheck": True}), root
        )
    return bad


def main(argv: list[str] | None = None) -> int:
    """Print the table; check the compose files against it (exit 1 on drift)."""
    p = argparse.ArgumentParser(prog="python -m grasp_ops.wiring", description=main.__doc__)
    p.add_argument("root", nargs="?", type=Path, default=Path.cwd(),
                   help="the repository root holding docker-compose.yml (default: here)")  # fmt: skip
    root = p.parse_args(sys.argv[1:] if argv is None else argv).root
    for w in WIRING:
        deps = ",".join(w.depends_on) or "-"
        print(f"{w.name:<9} {w.module:<20} {w.compose:<15} {w.image:<28} after {deps}")
    problems = drift(root)
    for p in problems:
        print(f"drift: {p}", file=sys.stderr)
    print("docker-compose.yml matches the table" if not problems else f"{len(problems)} drifts")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
