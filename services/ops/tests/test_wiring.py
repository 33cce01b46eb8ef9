"""The wiring table (grasp_ops.wiring) against docker-compose.yml, the Dockerfiles, pyprojects."""

import shutil
from pathlib import Path

import pytest

from grasp_bus import keys
from grasp_ops import stack, wiring

ROOT = Path(__file__).resolve().parents[3]


def test_compose_matches_the_table():
    assert wiring.drift(ROOT) == []


def test_grasp_stack_runs_the_table_in_order():
    rows = [(w.name, w.module) for w in wiring.WIRING if w.stack]
    assert rows == stack.SERVICES and [n for n, _ in rows] == list(keys.NEEDED)


@pytest.fixture
def tree(tmp_path):
    """A copy of the files the check reads, to break one at a time."""
    for pattern in (
        "docker-compose*.yml",
        "docker/*",
        "services/*/Dockerfile",
        "services/*/pyproject.toml",
    ):
        for src in ROOT.glob(pattern):
            dst = tmp_path / src.relative_to(ROOT)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    assert wiring.drift(tmp_path) == []
    return tmp_path


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    "file,old,new,says",
    [
        (
            "docker-compose.yml",
            "zgrasp/grasp-angle:0.1.0",
            "zgrasp/grasp-angle:9",
            "image zgrasp/grasp-angle:9",
        ),
        (
            "docker-compose.yml",
            "x-after-certs: &after-certs\n",
            "x-after-certs: &after-certs\n  grasp-sim: {condition: service_started}\n",
            "depends_on",
        ),
        (
            "docker-compose.yml",
            "  grasp-planner:\n",
            "  grasp-planer:\n",
            "no service grasp-planner",
        ),
        (
            "docker-compose.yml",
            "services/sim/Dockerfile",
            "services/sim/Dockerfile.dev",
            "dockerfile",
        ),
        (
            "services/sim/Dockerfile",
            '"grasp_ops.healthcheck", "sim"',
            '"grasp_ops.healthcheck", "x"',
            "HEALTHCHECK",
        ),
        (
            "services/planner/Dockerfile",
            'ENTRYPOINT ["grasp-planner"]',
            'ENTRYPOINT ["grasp"]',
            "ENTRYPOINT",
        ),
        (
            "services/angle/pyproject.toml",
            "grasp_angle.main:main",
            "grasp_angle.cli:main",
            "grasp-angle",
        ),
        ("docker-compose.open.yml", "  grasp-angle:\n", "  grasp-angel:\n", "grasp-angel is not"),
        (
            "docker/router.Dockerfile",
            '"router"]',
            '"sim"]',
            "docker/router.Dockerfile: HEALTHCHECK",
        ),
    ],
)
def test_drift_is_named(tree, file, old, new, says):
    _edit(tree / file, old, new)
    problems = wiring.drift(tree)
    assert problems and any(says in p for p in problems), problems


@pytest.mark.parametrize(
    "file,old,new,says",
    [
        # least privilege: a service that mounts another identity's volume, or a second one
        (
            "docker-compose.yml",
            'volumes: ["certs-detector:/certs:ro"]\n    # Faster',
            'volumes: ["certs-planner:/certs:ro"]\n    # Faster',
            "grasp-detector: certificate volumes ['certs-planner:/certs:ro']",
        ),
        (
            "docker-compose.yml",
            '"certs-angle:/certs:ro"',
            '"certs-angle:/certs:ro", "certs-planner:/p:ro"',
            "grasp-angle: certificate volumes",
        ),
        (
            "docker-compose.yml",
            "      - certs-planner:/identities/planner\n",
            "",
            "grasp-certs: volumes",
        ),
        ("docker-compose.yml", "  certs-sim:\n", "", "undeclared"),
        # secure by default: TLS, /certs, and after the init has finished
        (
            "docker-compose.yml",
            "GRASP_ZENOH_CONNECT: tls/zenoh",
            "GRASP_ZENOH_CONNECT: tcp/zenoh",
            "not tls",
        ),
        (
            "docker-compose.yml",
            "grasp-certs: {condition: service_completed_successfully}\n\nx-secure",
            "grasp-certs: {condition: service_started}\n\nx-secure",
            "without",
        ),
        (
            "docker-compose.yml",
            "  grasp-certs:\n    # one-shot",
            "  grasp-cert:\n    # one",
            "no service grasp-certs",
        ),
        # the open bus only by name, and then for every service
        (
            "docker-compose.open.yml",
            "  grasp-planner:\n    environment: *open\n",
            "",
            "grasp-planner stays secure",
        ),
        ("docker-compose.open.yml", 'command: ["--open"]', "command: []", "--open"),
        ("docker-compose.local.yml", '"--secure", "/certs", ', "", "is not secure"),
    ],
)
def test_insecure_wiring_is_named(tree, file, old, new, says):
    _edit(tree / file, old, new)
    problems = wiring.drift(tree)
    assert problems and any(says in p for p in problems), problems


def test_parser_reads_block_lists():
    doc = wiring.parse_compose("s:\n  volumes:\n    - a:/b\n    - 'c:/d:ro'\n  x: 1\n")
    assert doc == {"s": {"volumes": ["a:/b", "c:/d:ro"], "x": "1"}}


def test_parser_reads_anchors_merges_and_flow_values():
    doc = wiring.parse_compose(
        'x-a: &a\n  depends_on: [zenoh]\n  env: {K: "v # not a comment", L: 2}\n'
        "services:\n  s:\n    <<: *a\n    env: {K: w}  # a comment\n    cmd: ['-x', \"y\"]\n"
    )
    assert doc["services"]["s"] == {"depends_on": ["zenoh"], "env": {"K": "w"}, "cmd": ["-x", "y"]}
    assert doc["x-a"]["env"] == {"K": "v # not a comment", "L": "2"}


@pytest.mark.parametrize(
    "text", ["services:\n  - a: 1\n", "s:\n  - a\n    b: 2\n", "a: 1\n    b: 2\n", "just text\n"]
)
def test_parser_refuses_what_it_cannot_read(text):
    with pytest.raises(ValueError, match="line"):
        wiring.parse_compose(text)
