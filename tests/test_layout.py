"""The layout stays clear: no import circle inside a package, no service importing another
service at module level (they talk over the bus; shared code lives in grasp_bus and
grasp_robotics), and the contract free of torch, cv2 and mujoco."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p for p in ROOT.glob("services/*/grasp_*") if (p / "__init__.py").is_file())
SERVICES = {"grasp_sim", "grasp_detector", "grasp_angle", "grasp_planner", "grasp_operator"}
# Packages that are not services but build one: the detector's training and evaluation
# package trains the served detector on the sim's data (it is never installed in an image).
MAY_IMPORT = {"grasp_detector_train": {"grasp_detector", "grasp_sim"}}


def module_imports(path: Path) -> set[str]:
    """Modules imported at module level (not inside functions: those are deliberate and lazy)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, (ast.If, ast.Try)):  # e.g. guarded imports
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom) and sub.module and sub.level == 0:
                    out.add(sub.module)
    return out


def dotted(pkg: Path, path: Path) -> str:
    """grasp_bus/messages/core.py -> grasp_bus.messages.core (a package's __init__: its name)."""
    parts = [pkg.name, *path.relative_to(pkg).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def graph(pkg: Path) -> dict[str, set[str]]:
    mods = {dotted(pkg, p): p for p in pkg.rglob("*.py") if p != pkg / "__init__.py"}
    return {m: {i for i in module_imports(p) if i in mods and i != m} for m, p in mods.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(g[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_the_graph_sees_subpackages():
    g = graph(ROOT / "services/bus/grasp_bus")
    assert "grasp_bus.messages.core" in g["grasp_bus.messages"]


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("pkg", PACKAGES, ids=lambda p: p.name)
def test_no_import_circle_inside_a_package(pkg):
    assert find_cycle(graph(pkg)) is None, f"import circle: {' -> '.join(find_cycle(graph(pkg)))}"


@pytest.mark.parametrize("pkg", PACKAGES, ids=lambda p: p.name)
def test_no_service_imports_another_at_module_level(pkg):
    bad = []
    for path in pkg.rglob("*.py"):
        for mod in module_imports(path):
            top = mod.split(".")[0]
            if top in SERVICES and top != pkg.name and top not in MAY_IMPORT.get(pkg.name, ()):
                bad.append(f"{path.relative_to(ROOT)} imports {mod}")
    assert not bad, "\n".join(sorted(set(bad)))


def test_the_contract_loads_without_zenoh_torch_cv2_or_mujoco():
    pkg = ROOT / "services/bus/grasp_bus"
    mods = sorted(dotted(pkg, p) for p in pkg.rglob("*.py"))
    assert "grasp_bus.messages.core" in mods
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "print(sorted(m for m in ('torch', 'cv2', 'mujoco', 'zenoh') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"grasp_bus pulls in {r.stdout.strip()}"
