"""The architecture of DESIGN.md, checked: dependencies point one way.

Static rules read every module's import statements (including imports inside functions);
the runtime rule imports a module in a fresh interpreter and looks at ``sys.modules``.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _offenders(package: str, forbidden: tuple[str, ...]) -> list[str]:
    bad = []
    for path in _modules(package):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    return bad


@pytest.mark.parametrize("package", ["core", "models", "sim", "hardware"])
def test_lower_layers_never_import_the_server(package: str) -> None:
    assert _offenders(package, ("server",)) == []


def test_control_code_needs_no_web_framework() -> None:
    forbidden = ("fastapi", "uvicorn", "starlette", "server.app", "server.routes", "server.auth")
    assert _offenders("server/control", forbidden) == []


def test_routes_depend_on_the_backend_interface_not_on_the_app() -> None:
    assert _offenders("server/routes", ("server.app",)) == []


def test_inference_does_not_load_training_code() -> None:
    code = (
        "import json, sys; import models.inference.recognizer; "
        "print(json.dumps([m for m in sys.modules if m.startswith('models.training')]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout) == []


# The jobs of ``models/``, each a subpackage, and the jobs each may use (README, Layout).
# ``cli`` and ``bench`` sit on top and may use every job.
MODEL_JOBS: dict[str, tuple[str, ...]] = {
    "metrics": (),
    "backbone": (),
    "inference": ("backbone", "metrics"),
    "training": ("inference", "backbone", "metrics"),
    "experiment": ("training", "inference", "backbone", "metrics"),
}


@pytest.mark.parametrize("job", sorted(MODEL_JOBS))
def test_model_jobs_depend_one_way(job: str) -> None:
    allowed = {*MODEL_JOBS[job], job, "catalog"}
    forbidden = tuple(f"models.{j}" for j in (*MODEL_JOBS, "cli", "bench") if j not in allowed)
    assert _offenders(f"models/{job}", forbidden) == []


def test_control_code_needs_nothing_of_the_console_around_it() -> None:
    around = ("runtime", "study", "recording", "view3d", "bench", "cli", "db")
    assert _offenders("server/control", tuple(f"server.{p}" for p in around)) == []


@pytest.mark.parametrize("package", ["models", "server"])
def test_command_lines_and_benches_are_leaves(package: str) -> None:
    """Nothing but the command tree imports a CLI or a bench module."""
    bad = [
        o
        for o in _offenders(package, (f"{package}.cli", f"{package}.bench"))
        if not o.startswith((f"{package}/cli/", f"{package}/bench/"))
    ]
    assert bad == []


def _module_graph() -> dict[str, set[str]]:
    mods: dict[str, Path] = {}
    for package in ("core", "sim", "models", "hardware", "server", "grasp"):
        for path in _modules(package):
            parts = path.relative_to(ROOT).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return {m: {n for n in _imports(p) if n in mods and n != m} for m, p in mods.items()}


def test_no_import_cycles() -> None:
    """No two modules import each other, directly or around a circle (type-only imports
    count: a circle read by a newcomer is a circle)."""
    graph = _module_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                comp.append(w)
            if comp:
                cycles.append(sorted([v, *comp]))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert cycles == []
