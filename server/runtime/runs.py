"""The run folders the console's model picker offers: every folder directly under
``runs_dir`` (config) that holds a calibrated Bayesian run (``config.json``, ``head.pt``,
``calibrator.pt``), e.g. one written by ``grasp adapt``. A run is named by its folder
name; nothing outside ``runs_dir`` can be named."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from core.errors import UserError

#: A run's name: one folder name, no path separators, no leading dot.
NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
REQUIRED = ("config.json", "head.pt", "calibrator.pt")


def run_dir(runs_dir: Path, name: str) -> Path:
    """The folder of run ``name`` under ``runs_dir``; ``UserError`` when the name is not
    a plain folder name, or the folder is missing or holds no calibrated run."""
    if not NAME.match(name) or name in (".", ".."):
        raise UserError(f"{name!r} is not a run name (a folder name under runs_dir)")
    path = Path(runs_dir) / name
    if not path.is_dir():
        raise UserError(f"no run {name!r} in {runs_dir}")
    missing = [f for f in REQUIRED if not (path / f).is_file()]
    if missing:
        raise UserError(
            f"run {name!r} in {runs_dir} has no {', '.join(missing)}: the console runs "
            "calibrated runs (grasp train + grasp calibrate, or grasp adapt)"
        )
    return path


def _summary(path: Path) -> dict[str, Any] | None:
    try:
        config = json.loads((path / "config.json").read_text())
        kind = str(config["head"]["kind"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        metrics = json.loads((path / "metrics.json").read_text())
    except (OSError, ValueError):
        metrics = {}
    after = metrics.get("after") if isinstance(metrics, dict) else None
    train = config.get("train") or {}
    return {
        "name": path.name,
        "kind": kind,
        "classes": [str(c) for c in config.get("class_names", [])],
        "adapted_from": train.get("adapted_from"),
        "model_card": (path / "MODEL_CARD.md").is_file(),
        "eval_accuracy": after.get("accuracy") if isinstance(after, dict) else None,
        "eval_ece": after.get("ece") if isinstance(after, dict) else None,
    }


def list_runs(runs_dir: Path) -> list[dict[str, Any]]:
    """The calibrated runs under ``runs_dir``, by name (empty when it does not exist)."""
    root = Path(runs_dir)
    if not root.is_dir():
        return []
    out = []
    for path in sorted(root.iterdir()):
        if not path.is_dir() or not NAME.match(path.name):
            continue
        if not all((path / f).is_file() for f in REQUIRED):
            continue
        s = _summary(path)
        if s is not None:
            out.append(s)
    return out
