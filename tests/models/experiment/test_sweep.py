"""Sweep files, the unit executor and the CLI's --sweep/--ray checks (no Ray needed)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from models.experiment.executor import LocalExecutor, Unit, check_order, make_executor
from models.experiment.sweep import load_sweep, parse_sweep

GOOD = """
preset = "tiny"
seeds = [0, 1]
backbones = ["random", "default"]
models = ["GRU", "BMLP"]
calibrators = ["calnet", "isotonic"]
"""


def test_a_sweep_file_is_read_with_defaults(tmp_path: Path) -> None:
    f = tmp_path / "sweep.toml"
    f.write_text(GOOD)
    s = load_sweep(f)
    assert s.preset == "tiny" and s.seeds == (0, 1)
    assert s.models == ("BMLP", "GRU")  # canonical order
    assert s.calibrators == ("calnet", "isotonic")
    assert s.to_dict()["data_seed"] == 0
    minimal = parse_sweep({"preset": "quick", "seeds": [3], "backbones": ["random"]})
    assert minimal.models == ("BMLP", "BGRU", "MLP", "GRU") and minimal.calibrators == ("calnet",)


def test_checkpoint_paths_are_relative_to_the_sweep_file(tmp_path: Path) -> None:
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "mine.pt").write_bytes(b"x")
    s = parse_sweep({"preset": "tiny", "seeds": [0], "backbones": ["ckpt/mine.pt"]}, tmp_path)
    assert s.backbones == (str(tmp_path / "ckpt" / "mine.pt"),)
    assert s.backbone_folders() == {str(tmp_path / "ckpt" / "mine.pt"): "mine"}


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"seeds": [0], "backbones": ["random"]}, "preset is missing"),
        ({"preset": "huge", "seeds": [0], "backbones": ["random"]}, "unknown preset"),
        ({"preset": "tiny", "seeds": [], "backbones": ["random"]}, "seeds must be"),
        ({"preset": "tiny", "seeds": [0, -1], "backbones": ["random"]}, "seeds must be"),
        ({"preset": "tiny", "seeds": [1, 1], "backbones": ["random"]}, "twice"),
        ({"preset": "tiny", "seeds": "0,1", "backbones": ["random"]}, "seeds must be"),
        ({"preset": "tiny", "seeds": [0], "backbones": []}, "backbones must be"),
        ({"preset": "tiny", "seeds": [0], "backbones": ["nope.pt"]}, "does not exist"),
        ({"preset": "tiny", "seeds": [0], "backbones": ["random"], "models": ["CNN"]}, "unknown"),
        (
            {"preset": "tiny", "seeds": [0], "backbones": ["random"], "calibrators": ["platt"]},
            "unknown calibrators",
        ),
        ({"preset": "tiny", "seeds": [0], "backbones": ["random"], "seed": 1}, "unknown keys"),
        ({"preset": "tiny", "seeds": [0], "backbones": ["random"], "data_seed": -2}, "data_seed"),
    ],
)
def test_bad_sweeps_are_refused_with_the_reason(
    doc: dict[str, Any], message: str, tmp_path: Path
) -> None:
    with pytest.raises(UserError, match=message):
        parse_sweep(doc, tmp_path)


def test_unreadable_sweep_files(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        load_sweep(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("preset = [")
    with pytest.raises(UserError, match="not valid TOML"):
        load_sweep(bad)


def test_two_backbones_in_one_folder_are_refused(tmp_path: Path) -> None:
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "bb.pt").write_bytes(b"x")
    s = parse_sweep({"preset": "tiny", "seeds": [0], "backbones": ["a/bb.pt", "b/bb.pt"]}, tmp_path)
    with pytest.raises(UserError, match="share the folder"):
        s.backbone_folders()


def _append(log: list[str], item: str) -> str:
    log.append(item)
    return item.upper()


def test_local_executor_runs_units_in_order_and_checks_it() -> None:
    log: list[str] = []
    units = [Unit("a:1", _append, (log, "x")), Unit("b:1", _append, (log, "y"), after=("a:1",))]
    assert LocalExecutor().run(units) == {"a:1": "X", "b:1": "Y"}
    assert log == ["x", "y"]
    with pytest.raises(ValueError, match="do not come before"):
        check_order(list(reversed(units)))
    with pytest.raises(ValueError, match="twice"):
        check_order([units[0], units[0]])


def test_ray_is_imported_only_when_asked_for() -> None:
    code = (
        "import sys, grasp.cli, models.cli.experiment\n"
        "import models.experiment.pipeline, models.experiment.sweep\n"
        "from models.experiment.executor import make_executor\n"
        "make_executor(None)\n"
        "assert 'ray' not in sys.modules, 'ray was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parents[3])


def test_missing_ray_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    with pytest.raises(UserError, match=r"grasp-console\[cluster\]"):
        make_executor("auto")
    with pytest.raises(UserError, match="--ray needs"):
        make_executor("  ")


def test_cli_refuses_bad_sweep_use(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grasp.cli import main

    f = tmp_path / "sweep.toml"
    f.write_text(GOOD)
    out = tmp_path / "out"
    assert main(["experiment", "--sweep", str(f), "--out", str(out), "--seeds", "0,1"]) == 2
    assert "leave out --seeds" in capsys.readouterr().err
    f.write_text('preset = "tiny"\nseeds = [0]\n')
    assert main(["experiment", "--sweep", str(f), "--out", str(out)]) == 2
    assert "backbones is missing" in capsys.readouterr().err
    assert not out.exists()


def test_a_sweep_refuses_a_folder_of_something_else(tmp_path: Path) -> None:
    import json

    from models.experiment.sweep import run_sweep

    sweep = parse_sweep({"preset": "tiny", "seeds": [0], "backbones": ["random"]})
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="holds no sweep"):
        run_sweep(sweep, foreign, progress=False)
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]
    other = tmp_path / "other"
    other.mkdir()
    index = {"sweep": {**sweep.to_dict(), "seeds": [1]}, "cells": []}
    (other / "sweep.json").write_text(json.dumps(index))
    with pytest.raises(UserError, match="another sweep"):
        run_sweep(sweep, other, progress=False)
    assert json.loads((other / "sweep.json").read_text()) == index
