"""Sweeps: one experiment preset over backbones × models × calibrators × seeds.

A sweep file is TOML::

    preset = "quick"                        # tiny | quick | paper
    seeds = [0, 1, 2]                       # training and MC-mask seeds
    backbones = ["default", "random", "ckpt/backbone.pt"]   # paths: relative to this file
    models = ["BMLP", "BGRU", "MLP", "GRU"] # optional; default all four
    calibrators = ["calnet", "temperature"] # optional; default ["calnet"]
    data_seed = 0                           # optional; default the first seed

Every cell (backbone × calibrator) is reported with the mean ± sd over the seeds. The
units are shared where they can be: one dataset (rendered with ``data_seed``) for all,
features once per backbone, one training run per backbone × model × seed (the calibrator
only picks the headline confidence of the report, from per-frame results that hold all of
them). Layout of ``OUT``::

    sweep.json                       the sweep, and one line per cell (its summary, claims)
    dataset/                         the shared dataset and its feature caches
    <backbone>/seed-N/               runs/ and results/ of one backbone and seed
    <backbone>/<calibrator>/         metrics.json + report.html: mean ± sd over the seeds
    <backbone>/<calibrator>/seed-N/  metrics.json, report.html and figures of one seed
"""

from __future__ import annotations

import json
import logging
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import UserError
from models.experiment.executor import Executor, LocalExecutor
from models.experiment.pipeline import (
    CALIBRATORS,
    EXPERIMENT_PRESETS,
    display_path,
    finish_experiment,
    merge_units,
    plan_experiment,
)
from models.experiment.report import MODELS

__all__ = ["Sweep", "load_sweep", "parse_sweep", "run_sweep"]

log = logging.getLogger(__name__)

_KEYS = ("preset", "seeds", "backbones", "models", "calibrators", "data_seed")
SWEEP_FILE = "sweep.json"


@dataclass(frozen=True)
class Sweep:
    preset: str
    seeds: tuple[int, ...]
    backbones: tuple[str, ...]  # "default", "random" or a checkpoint path
    models: tuple[str, ...] = MODELS
    calibrators: tuple[str, ...] = ("calnet",)
    data_seed: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "seeds": list(self.seeds),
            # checkpoint files as reports name them (not by the machine's absolute path)
            "backbones": [
                b if b in ("default", "random") else display_path(b) for b in self.backbones
            ],
            "models": list(self.models),
            "calibrators": list(self.calibrators),
            "data_seed": self.data_seed if self.data_seed is not None else self.seeds[0],
        }

    def backbone_folders(self) -> dict[str, str]:
        """Backbone → its folder name under OUT (``default``, ``random`` or the file stem)."""
        out: dict[str, str] = {}
        for bb in self.backbones:
            name = bb if bb in ("default", "random") else Path(bb).stem
            name = re.sub(r"[^A-Za-z0-9._-]", "_", name)
            if name in out.values():
                raise UserError(
                    f"sweep: two backbones would share the folder {name!r}; rename one file"
                )
            out[bb] = name
        return out


def _names(doc: dict[str, Any], key: str, allowed: tuple[str, ...] | None) -> tuple[str, ...]:
    v = doc[key]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise UserError(f"sweep: {key} must be a non-empty list of names; got {v!r}")
    if len(set(v)) != len(v):
        raise UserError(f"sweep: {key} lists a name twice: {v}")
    if allowed is not None:
        bad = [x for x in v if x not in allowed]
        if bad:
            raise UserError(f"sweep: unknown {key} {bad}; choose from {', '.join(allowed)}")
    return tuple(v)


def parse_sweep(doc: dict[str, Any], base: Path = Path(".")) -> Sweep:
    """Validate a parsed sweep file (paths of backbones relative to ``base``)."""
    unknown = sorted(set(doc) - set(_KEYS))
    if unknown:
        raise UserError(f"sweep: unknown keys {unknown}; a sweep has {', '.join(_KEYS)}")
    for key in ("preset", "seeds", "backbones"):
        if key not in doc:
            raise UserError(f"sweep: {key} is missing")
    preset = doc["preset"]
    if preset not in EXPERIMENT_PRESETS:
        raise UserError(
            f"sweep: unknown preset {preset!r}; choose from {', '.join(sorted(EXPERIMENT_PRESETS))}"
        )
    seeds = doc["seeds"]
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
    ):
        raise UserError(
            f"sweep: seeds must be a non-empty list of whole numbers ≥ 0; got {seeds!r}"
        )
    if len(set(seeds)) != len(seeds):
        raise UserError(f"sweep: seeds lists a seed twice: {seeds}")
    backbones = []
    for bb in _names(doc, "backbones", None):
        if bb in ("default", "random"):
            backbones.append(bb)
            continue
        path = (base / bb) if not Path(bb).is_absolute() else Path(bb)
        if not path.is_file():
            raise UserError(
                f"sweep: backbone checkpoint {bb} does not exist (looked at {path}); give a "
                "checkpoint file, 'default' or 'random'"
            )
        backbones.append(str(path))
    models = _names(doc, "models", MODELS) if "models" in doc else MODELS
    calibrators = _names(doc, "calibrators", CALIBRATORS) if "calibrators" in doc else ("calnet",)
    data_seed = doc.get("data_seed")
    if data_seed is not None and (
        not isinstance(data_seed, int) or isinstance(data_seed, bool) or data_seed < 0
    ):
        raise UserError(f"sweep: data_seed must be a whole number ≥ 0; got {data_seed!r}")
    return Sweep(
        preset=preset,
        seeds=tuple(seeds),
        backbones=tuple(backbones),
        models=tuple(m for m in MODELS if m in models),
        calibrators=calibrators,
        data_seed=data_seed,
    )


def load_sweep(path: Path) -> Sweep:
    """Read and validate a sweep file (TOML); UserError naming what is wrong."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"sweep file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"cannot read the sweep file {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"sweep file {path} is not valid TOML: {e}") from None
    return parse_sweep(doc, path.parent)


def _check_out(out: Path, sweep: Sweep) -> None:
    from core.atomic import write_json_atomic

    index = out / SWEEP_FILE
    if index.is_file():
        old = json.loads(index.read_text()).get("sweep")
        if old != sweep.to_dict():
            raise UserError(f"{out} holds another sweep ({old}); choose another --out or delete it")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out} is not an empty folder and holds no sweep; choose another --out")
    write_json_atomic(index, {"sweep": sweep.to_dict(), "cells": []})


def run_sweep(
    sweep: Sweep,
    out: Path,
    *,
    executor: Executor | None = None,
    progress: bool = True,
    command: str = "",
    workers: int = 1,
) -> dict[str, Any]:
    """Run every unit of the sweep (through ``executor``), then report each cell."""
    from core.atomic import write_json_atomic
    from models.experiment.seeds import summarize_seeds

    out = Path(out)
    _check_out(out, sweep)
    preset = EXPERIMENT_PRESETS[sweep.preset]
    folders = sweep.backbone_folders()
    data_seed = sweep.data_seed if sweep.data_seed is not None else sweep.seeds[0]
    plans = {
        (bb, s): plan_experiment(
            preset,
            out / folders[bb] / f"seed-{s}",
            seed=s,
            data_seed=data_seed,
            backbone=None if bb == "default" else bb,
            dataset=out / "dataset",
            progress=progress,
            command=command,
            workers=workers,
            models=sweep.models,
        )
        for bb in sweep.backbones
        for s in sweep.seeds
    }
    ran = (executor or LocalExecutor()).run(merge_units(plans.values()), progress=progress)
    cells = []
    for bb in sweep.backbones:
        for cal in sweep.calibrators:
            cell = out / folders[bb] / cal
            per_seed = {
                s: finish_experiment(
                    plans[(bb, s)], ran, report_dir=cell / f"seed-{s}", calibrator=cal
                )
                for s in sweep.seeds
            }
            summary = summarize_seeds(cell, per_seed)
            cells.append(
                {
                    "backbone": bb if bb in ("default", "random") else folders[bb],
                    "calibrator": cal,
                    "metrics": str((cell / "metrics.json").relative_to(out)),
                    "claims": {c["name"]: c["passed"] for c in summary["claims"]},
                }
            )
    doc = {"sweep": sweep.to_dict(), "cells": cells}
    write_json_atomic(out / SWEEP_FILE, doc)
    log.info("sweep of %d cells done: %s", len(cells), out)
    return doc
