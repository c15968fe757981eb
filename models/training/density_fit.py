"""Fitting a run's feature-density gate (``grasp density``).

The Gaussian (:mod:`models.inference.density`) is fitted on the backbone features of
the run's training split — every ``every``-th frame, which is plenty for 4 means and a
shrunk covariance and spares the backbone most of the split — with the trials' targets
as classes. The thresholds are chosen on the clean validation split: the smallest
feature distance that lets ``keep`` (default 95 %) of the evident validation frames the
head gets right through, so the gate costs at most 1 − ``keep`` of the clean frames on
which autonomy should act; with ``norm_share`` > 0 also a floor on the feature norm at
the ``norm_share · (1 − keep)`` quantile, the distance threshold then placed so that
``keep`` pass both (measured on the corruption benchmark, the distance alone blocked
more confident errors for the same cost: docs/recognition.md). Corrupted frames are
never used to place them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from models.inference.density import (
    FeatureDensity,
    choose_threshold,
    choose_thresholds,
    fit_density,
)

__all__ = ["GateReport", "fit_gate", "subsampled_features"]


def subsampled_features(
    dataset_root: Path,
    split: str,
    backbone: Any,
    *,
    every: int,
    batch: int = 64,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features, targets and row numbers of every ``every``-th frame of ``split``
    (cached as ``features/<backbone id>/<split>.every<N>.npy`` for the same split
    content and backbone)."""
    from tqdm import tqdm

    from models.backbone.features import FEATURES_DIR, cached_features, split_fingerprint
    from sim.dataset import load_split

    if every < 1:
        raise UserError(f"--every must be at least 1; got {every}")
    root = Path(dataset_root)
    sp = load_split(root, split)
    rows = np.arange(0, len(sp.frames), every)
    targets = np.asarray(sp.labels["target"]).astype(np.int64)[rows]
    key = {
        "version": 1,
        "backbone_id": str(backbone.id),
        "split": split,
        "split_fingerprint": split_fingerprint(sp),
        "frames": int(rows.size),
        "every": int(every),
    }

    def compute() -> np.ndarray:
        feats = []
        bar = tqdm(
            total=int(rows.size), desc=f"features {split}", unit="frame", disable=not progress
        )
        for b in sp.frames.iter_batches(batch, rows):
            feats.append(np.asarray(backbone.features(b), dtype=np.float32))
            bar.update(len(b))
        bar.close()
        return np.concatenate(feats, axis=0)

    npy = root / FEATURES_DIR / str(backbone.id) / f"{split}.every{every}.npy"
    return cached_features(npy, key, int(rows.size), compute), targets, rows


@dataclass(frozen=True)
class GateReport:
    train_frames: int
    threshold: float
    min_norm: float | None
    keep: float
    val_frames: int  # evident right validation frames the threshold was chosen on
    val_pass_evident_right: float
    val_pass_all: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "train_frames": self.train_frames,
            "threshold": self.threshold,
            "min_norm": self.min_norm,
            "keep": self.keep,
            "val_frames": self.val_frames,
            "val_pass_evident_right": self.val_pass_evident_right,
            "val_pass_all": self.val_pass_all,
        }


def fit_gate(
    train_feats: np.ndarray,
    train_targets: np.ndarray,
    num_classes: int,
    val_feats: np.ndarray,
    val_right: np.ndarray,
    val_evident: np.ndarray,
    *,
    keep: float = 0.95,
    norm_share: float = 0.0,
) -> tuple[FeatureDensity, GateReport]:
    """The density of the training features with its threshold placed on the clean
    validation frames (see the module docstring). Frames of undefined targets (−1) are
    left out of the fit."""
    t = np.asarray(train_targets).astype(np.int64)
    known = t >= 0
    dens = fit_density(np.asarray(train_feats)[known], t[known], num_classes)
    d = dens.distance(val_feats)
    norm = np.linalg.norm(np.asarray(val_feats, dtype=np.float64), axis=1)
    sel = np.asarray(val_right, dtype=bool) & np.asarray(val_evident, dtype=bool)
    if not sel.any():
        raise UserError("no evident validation frame is recognised correctly: no gate to place")
    if norm_share > 0:
        dens.threshold, dens.min_norm = choose_thresholds(
            d[sel], norm[sel], keep, norm_share=norm_share
        )
    else:
        dens.threshold = choose_threshold(d[sel], keep)
    passes = dens.passes(d, norm)
    report = GateReport(
        train_frames=int(known.sum()),
        threshold=float(dens.threshold),
        min_norm=dens.min_norm,
        keep=float(keep),
        val_frames=int(sel.sum()),
        val_pass_evident_right=float(passes[sel].mean()),
        val_pass_all=float(passes.mean()),
    )
    dens.info.update(report.to_dict())
    return dens, report
