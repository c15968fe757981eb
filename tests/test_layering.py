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
        "import json, sys; import models.recognizer; "
        "print(json.dumps([m for m in ('models.train', 'models.losses') if m in sys.modules]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout) == []
