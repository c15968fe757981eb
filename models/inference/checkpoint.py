"""Saving and loading a trained run: head + calibrator + config.

A run folder holds

* ``config.json`` — model kind and shape (``head``), class names, backbone id and input
  size, backbone feature dim, extra inputs, default T and seed, training settings;
* ``head.pt`` — ``{"kind", "num_classes", "in_dim", "state_dict"}`` (torch.save, loaded
  with ``weights_only=True``);
* ``calibrator.pt`` — the calibration network (after ``grasp calibrate``), same wrapping;
* ``metrics.json`` — training / calibration metrics;
* ``density.npz`` — optional, the feature-density gate (``grasp density``,
  :mod:`models.inference.density`).

Every file is written atomically. Loading checks each file against the config and against
what the caller expects; any mismatch or unreadable file raises :class:`CheckpointError`
(a ``UserError`` and a ``ValueError``) naming the file and the mismatch.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from core.atomic import write_bytes_atomic, write_json_atomic
from core.errors import UserError
from models.inference.calibration import Calibrator
from models.inference.density import DENSITY_FILE, FeatureDensity, load_density
from models.inference.heads import Head, HeadSpec, build_head

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
HEAD_FILE = "head.pt"
CALIBRATOR_FILE = "calibrator.pt"
METRICS_FILE = "metrics.json"


class CheckpointError(UserError, ValueError):
    """A run folder or checkpoint file is missing, corrupt, or does not match."""


@dataclass(frozen=True)
class RunConfig:
    head: HeadSpec
    class_names: tuple[str, ...]
    feature_dim: int  # backbone features; head.in_dim = feature_dim + extra_dim
    backbone_id: str | None = None
    input_size: int | None = None
    extra: tuple[str, ...] = ()
    extra_dim: int = 0
    T: int = 100
    seed: int = 0
    train: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.class_names) != self.head.num_classes:
            raise ValueError(
                f"{len(self.class_names)} class names for a head with "
                f"{self.head.num_classes} classes"
            )
        if self.feature_dim + self.extra_dim != self.head.in_dim:
            raise ValueError(
                f"feature_dim {self.feature_dim} + extra_dim {self.extra_dim} != head in_dim "
                f"{self.head.in_dim}"
            )

    @property
    def kind(self) -> str:
        return self.head.kind

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION,
            "head": self.head.to_dict(),
            "class_names": list(self.class_names),
            "feature_dim": self.feature_dim,
            "backbone_id": self.backbone_id,
            "input_size": self.input_size,
            "extra": list(self.extra),
            "extra_dim": self.extra_dim,
            "T": self.T,
            "seed": self.seed,
            "train": self.train,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        return cls(
            head=HeadSpec.from_dict(d["head"]),
            class_names=tuple(str(c) for c in d["class_names"]),
            feature_dim=int(d["feature_dim"]),
            backbone_id=d.get("backbone_id"),
            input_size=(int(d["input_size"]) if d.get("input_size") is not None else None),
            extra=tuple(str(e) for e in d.get("extra", ())),
            extra_dim=int(d.get("extra_dim", 0)),
            T=int(d.get("T", 100)),
            seed=int(d.get("seed", 0)),
            train=dict(d.get("train", {})),
        )


@dataclass
class Run:
    dir: Path
    config: RunConfig
    head: Head
    calibrator: Calibrator | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    density: FeatureDensity | None = None


def _to_bytes(obj: dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_run(
    run_dir: Path,
    config: RunConfig,
    head: Head,
    *,
    metrics: dict[str, Any] | None = None,
) -> None:
    """Write config, head weights and metrics into ``run_dir`` (created if needed)."""
    run_dir = Path(run_dir)
    if head.spec != config.head:
        raise ValueError(f"head {head.spec} does not match config {config.head}")
    blob = {
        "kind": config.kind,
        "num_classes": config.head.num_classes,
        "in_dim": config.head.in_dim,
        "state_dict": {k: v.detach().cpu() for k, v in head.state_dict().items()},
    }
    write_bytes_atomic(run_dir / HEAD_FILE, _to_bytes(blob))
    write_json_atomic(run_dir / CONFIG_FILE, config.to_dict())
    write_json_atomic(run_dir / METRICS_FILE, metrics or {})


def save_calibrator(run_dir: Path, cal: Calibrator, report: dict[str, Any] | None = None) -> None:
    """Store the calibrator in ``run_dir`` and merge ``report`` into metrics.json."""
    run_dir = Path(run_dir)
    blob = {"kind": "calibrator", "state_dict": {k: v.cpu() for k, v in cal.state_dict().items()}}
    write_bytes_atomic(run_dir / CALIBRATOR_FILE, _to_bytes(blob))
    if report is not None:
        metrics = _read_json(run_dir / METRICS_FILE) if (run_dir / METRICS_FILE).exists() else {}
        metrics["calibration"] = report
        write_json_atomic(run_dir / METRICS_FILE, metrics)


def _missing(path: Path) -> str:
    return f"{path} is missing; is this a run folder made by grasp train?"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(_missing(path)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is not readable JSON ({e}); retrain the run") from e
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} should hold a JSON object")
    return data


def _read_blob(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise CheckpointError(_missing(path))
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(e).__name__})") from e
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise CheckpointError(f"{path} is not a checkpoint written by grasp (no state_dict)")
    return blob


def load_config(run_dir: Path) -> RunConfig:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"run folder {run_dir} does not exist; train one with grasp train")
    path = run_dir / CONFIG_FILE
    data = _read_json(path)
    if data.get("format") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format {data.get('format')!r}; this version reads {FORMAT_VERSION}"
        )
    try:
        return RunConfig.from_dict(data)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path} is incomplete or inconsistent: {e}") from e


def load_run(
    run_dir: Path,
    *,
    expect_kind: str | None = None,
    expect_classes: tuple[str, ...] | None = None,
    require_calibrator: bool = False,
) -> Run:
    """Load a run folder; check it against ``expect_kind`` / ``expect_classes``."""
    run_dir = Path(run_dir)
    config = load_config(run_dir)
    if expect_kind is not None and config.kind != expect_kind:
        raise CheckpointError(
            f"{run_dir / CONFIG_FILE}: run is a {config.kind} model, expected {expect_kind}"
        )
    if expect_classes is not None and tuple(expect_classes) != config.class_names:
        raise CheckpointError(
            f"{run_dir / CONFIG_FILE}: run has {len(config.class_names)} classes "
            f"{list(config.class_names)}, expected {len(expect_classes)} {list(expect_classes)}"
        )
    head_path = run_dir / HEAD_FILE
    blob = _read_blob(head_path)
    if blob.get("kind") != config.kind:
        raise CheckpointError(
            f"{head_path} holds a {blob.get('kind')} head but {CONFIG_FILE} says {config.kind}"
        )
    if blob.get("num_classes") != config.head.num_classes:
        raise CheckpointError(
            f"{head_path} has {blob.get('num_classes')} classes but {CONFIG_FILE} says "
            f"{config.head.num_classes}"
        )
    if blob.get("in_dim") != config.head.in_dim:
        raise CheckpointError(
            f"{head_path} takes {blob.get('in_dim')} inputs but {CONFIG_FILE} says "
            f"{config.head.in_dim}"
        )
    head = build_head(config.head)
    _load_state(head, blob["state_dict"], head_path)
    head.eval()
    cal: Calibrator | None = None
    cal_path = run_dir / CALIBRATOR_FILE
    if cal_path.exists():
        cblob = _read_blob(cal_path)
        if cblob.get("kind") != "calibrator":
            raise CheckpointError(f"{cal_path} is not a calibrator checkpoint")
        cal = Calibrator()
        _load_state(cal, cblob["state_dict"], cal_path)
        cal.eval()
    elif require_calibrator:
        raise CheckpointError(
            f"{cal_path} is missing; run grasp calibrate --run {run_dir} --data DIR first"
        )
    metrics_path = run_dir / METRICS_FILE
    metrics = _read_json(metrics_path) if metrics_path.exists() else {}
    density: FeatureDensity | None = None
    density_path = run_dir / DENSITY_FILE
    if density_path.exists():
        try:
            density = load_density(density_path)
        except ValueError as e:
            raise CheckpointError(f"{e}; refit it with grasp density --run {run_dir}") from e
        if density.dim != config.feature_dim:
            raise CheckpointError(
                f"{density_path} is a density of {density.dim} features; the head takes "
                f"{config.feature_dim} backbone features"
            )
    return Run(
        dir=run_dir, config=config, head=head, calibrator=cal, metrics=metrics, density=density
    )


def _load_state(module: torch.nn.Module, state: Any, path: Path) -> None:
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: state_dict is not a mapping")
    want = module.state_dict()
    missing = sorted(set(want) - set(state))
    unexpected = sorted(set(state) - set(want))
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not fit this model: missing {missing[:4]}, unexpected {unexpected[:4]}"
        )
    for k, v in want.items():
        got = state[k]
        if not isinstance(got, torch.Tensor) or tuple(got.shape) != tuple(v.shape):
            shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
            raise CheckpointError(
                f"{path}: {k} has shape {shape}, the model needs {tuple(v.shape)}"
            )
    module.load_state_dict(state)
