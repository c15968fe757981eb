"""A dataset split as the heads see it: per-frame backbone features, targets, trial
boundaries and evident-segment flags (:class:`FeatureSet`), loaded from the feature cache
and the split's labels (:func:`load_feature_set`), plus the extra inputs a head may be
trained with (the arm velocity). Used by training, calibration, evaluation and the
recognizer; needs no torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError

EXTRA_INPUTS: tuple[str, ...] = ("velocity",)


@dataclass
class FeatureSet:
    """Per-frame features of one split with the labels training needs.

    ``trials`` holds one index array per trial (rows of ``feats``, in time order).
    ``evident`` marks frames on evident segments (None when the split has no such label).
    """

    feats: np.ndarray
    targets: np.ndarray
    trials: list[np.ndarray]
    evident: np.ndarray | None = None
    class_names: tuple[str, ...] = ()
    extra_names: tuple[str, ...] = ()
    extra_dim: int = 0

    def __post_init__(self) -> None:
        self.feats = np.ascontiguousarray(self.feats, dtype=np.float32)
        self.targets = np.asarray(self.targets, dtype=np.int64).reshape(-1)
        if self.feats.ndim != 2 or self.feats.shape[0] != self.targets.shape[0]:
            raise ValueError(
                f"features (N, D) and targets (N,) disagree: {self.feats.shape}, "
                f"{self.targets.shape}"
            )
        if self.evident is not None:
            self.evident = np.asarray(self.evident, dtype=bool).reshape(-1)
        self.trials = [np.asarray(t, dtype=np.int64) for t in self.trials]

    def __len__(self) -> int:
        return int(self.feats.shape[0])

    @property
    def dim(self) -> int:
        return int(self.feats.shape[1])

    def with_extra(self, names: tuple[str, ...], extra: np.ndarray) -> FeatureSet:
        """A copy with ``extra`` (N, E) concatenated to the features."""
        extra = np.asarray(extra, dtype=np.float32).reshape(len(self), -1)
        return FeatureSet(
            feats=np.concatenate([self.feats, extra], axis=1),
            targets=self.targets,
            trials=self.trials,
            evident=self.evident,
            class_names=self.class_names,
            extra_names=tuple(names),
            extra_dim=self.extra_dim + int(extra.shape[1]),
        )


def concat_feature_sets(sets: list[FeatureSet]) -> FeatureSet:
    """One set of the frames and trials of ``sets``, in order (the same inputs and
    classes; evident flags kept only when every set has them)."""
    if not sets:
        raise ValueError("no feature sets to join")
    first = sets[0]
    for fs in sets[1:]:
        if fs.dim != first.dim or fs.extra_names != first.extra_names:
            raise ValueError(f"feature sets differ: {fs.dim} vs {first.dim} inputs")
        if fs.class_names and first.class_names and fs.class_names != first.class_names:
            raise ValueError(f"feature sets name other classes: {fs.class_names}")
    offsets = np.cumsum([0, *(len(fs) for fs in sets)])
    flags = [fs.evident for fs in sets if fs.evident is not None]
    return FeatureSet(
        feats=np.concatenate([fs.feats for fs in sets], axis=0),
        targets=np.concatenate([fs.targets for fs in sets]),
        trials=[t + int(o) for fs, o in zip(sets, offsets, strict=False) for t in fs.trials],
        evident=np.concatenate(flags) if len(flags) == len(sets) else None,
        class_names=first.class_names,
        extra_names=first.extra_names,
        extra_dim=first.extra_dim,
    )


# --- loading splits -------------------------------------------------------------------


def _column(labels: Any, *names: str) -> np.ndarray | None:
    """A label column by the first name present (dict, structured array or DataFrame)."""
    for n in names:
        try:
            col = labels[n]
        except (KeyError, ValueError, IndexError, TypeError):
            continue
        return np.asarray(col)
    return None


def _trial_indices(split: Any, trial_col: np.ndarray | None, n: int) -> list[np.ndarray]:
    """One index array per trial, in time order.

    Uses ``split.trials()`` when the split has it (``sim.dataset.Split`` yields
    ``(trial id, slice)``); otherwise groups rows by the trial id column.
    """
    trials_fn = getattr(split, "trials", None)
    if callable(trials_fn):
        out = []
        for t in trials_fn():
            rows = t[1] if isinstance(t, tuple) and len(t) == 2 else t
            if isinstance(rows, slice):
                out.append(np.arange(*rows.indices(n)))
            else:
                out.append(np.asarray(rows, dtype=np.int64))
        return out
    if trial_col is None:
        raise ValueError("split has neither .trials() nor a trial id column")
    return [np.flatnonzero(trial_col == t) for t in np.unique(trial_col)]


def _class_names(root: Path, split: Any) -> tuple[str, ...]:
    names = getattr(split, "class_names", None)
    if not names:
        try:
            from sim.dataset import read_manifest

            names = read_manifest(root).get("class_names")
        except (ImportError, OSError, ValueError, UserError):
            names = None
    return tuple(str(c) for c in names) if names else ()


def load_feature_set(
    root: Path,
    split_name: str,
    *,
    backbone: Any,
    extra: tuple[str, ...] = (),
    progress: bool = True,
) -> FeatureSet:
    """Backbone features (cached by ``models.backbone.features``) and labels of one dataset split.

    ``extra=("velocity",)`` appends the camera (arm) velocity ``vel_x, vel_y, vel_z``.
    Frames of undefined targets keep the label −1.
    """
    from models.backbone.features import extract_features
    from sim.dataset import load_split

    root = Path(root)
    split = load_split(root, split_name)
    labels = split.labels
    feats = np.asarray(
        extract_features(root, split_name, backbone, progress=progress), dtype=np.float32
    )
    targets = _column(labels, "target", "target_id", "label")
    if targets is None:
        raise UserError(f"split {split_name!r} in {root} has no target column")
    if len(targets) != len(feats):
        raise UserError(
            f"split {split_name!r} in {root}: {len(targets)} labels but {len(feats)} feature "
            "rows; re-extract the features (grasp features --force)"
        )
    evident = _column(labels, "evident")
    trials = _trial_indices(split, _column(labels, "trial", "trial_id"), len(targets))
    fs = FeatureSet(
        feats=feats,
        targets=targets.astype(np.int64),
        trials=trials,
        evident=evident,
        class_names=_class_names(root, split),
    )
    for name in extra:
        if name not in EXTRA_INPUTS:
            raise UserError(f"unknown extra input {name!r}; choose from {', '.join(EXTRA_INPUTS)}")
        col = _velocity(labels)
        if col is None:
            raise UserError(f"split {split_name!r} in {root} has no arm velocity labels")
        fs = fs.with_extra((*fs.extra_names, name), col)
    return fs


def _velocity(labels: Any) -> np.ndarray | None:
    parts = [_column(labels, f"vel_{a}", f"velocity_{a}") for a in "xyz"]
    if all(p is not None for p in parts):
        return np.stack([np.asarray(p, dtype=np.float32) for p in parts if p is not None], axis=1)
    v = _column(labels, "velocity")
    if v is not None:
        return np.asarray(v, dtype=np.float32).reshape(len(v), -1)
    return None


def extra_from_meta(names: tuple[str, ...], meta: dict[str, object], dim: int) -> np.ndarray:
    """Extra inputs for a live frame from ``Frame.meta`` (e.g. ``meta["velocity"]``)."""
    parts = []
    for n in names:
        if n not in meta:
            raise ValueError(
                f"this model needs frame.meta[{n!r}] (trained with --extra {n}); the frame has "
                f"{sorted(meta)}"
            )
        parts.append(np.asarray(meta[n], dtype=np.float32).reshape(-1))
    out = np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
    if out.shape[0] != dim:
        raise ValueError(f"extra inputs {names} have {out.shape[0]} values, the model needs {dim}")
    return out
