"""Corrupted copies of validation frames, for fitting a calibrator (and choosing a gate)
on frames that include what a real camera does to an image.

Each frame gets one corruption of :mod:`sim.corruptions`, drawn uniformly, at a
severity drawn uniformly from 1–5. Both draws and the corruption's own randomness are
seeded by ``(seed, crc32("calibration:" + split), frame number)``: another seed space
than the corruption benchmark's ``(seed, crc32(split), frame)``, and the benchmark's
test splits are never used for fitting.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CorruptionDraw",
    "corrupt_batch",
    "corrupted_batches",
    "corrupted_features",
    "draw_corruptions",
]


@dataclass(frozen=True)
class CorruptionDraw:
    """Per frame: the corruption's index in ``sim.corruptions.CORRUPTIONS`` and its
    severity (1–5)."""

    corruption: np.ndarray
    severity: np.ndarray


def _key(seed: int, split: str) -> tuple[int, int]:
    return int(seed), zlib.crc32(f"calibration:{split}".encode())


def draw_corruptions(
    frame_ids: np.ndarray, *, seed: int, split: str, names: tuple[str, ...] | None = None
) -> CorruptionDraw:
    """The corruption and severity of every frame (``names``: the corruptions to draw
    from, default all)."""
    from sim.corruptions import CORRUPTIONS, SEVERITIES

    pool = [CORRUPTIONS.index(n) for n in (names or CORRUPTIONS)]
    ids = np.asarray(frame_ids, dtype=np.int64).reshape(-1)
    c = np.empty(ids.size, dtype=np.int64)
    s = np.empty(ids.size, dtype=np.int64)
    for j, i in enumerate(ids.tolist()):
        rng = np.random.default_rng([*_key(seed, split), int(i), 1])
        c[j] = pool[int(rng.integers(len(pool)))]
        s[j] = int(rng.integers(1, len(SEVERITIES) + 1))
    return CorruptionDraw(corruption=c, severity=s)


def corrupt_batch(
    frames: np.ndarray, frame_ids: np.ndarray, draw: CorruptionDraw, *, seed: int, split: str
) -> np.ndarray:
    """``frames`` (N, H, W, 3) uint8, each with its drawn corruption."""
    from sim.corruptions import CORRUPTIONS, corrupt

    key = _key(seed, split)
    out = [
        corrupt(f, CORRUPTIONS[int(c)], int(s), seed=(*key, int(i)))
        for f, i, c, s in zip(frames, frame_ids, draw.corruption, draw.severity, strict=True)
    ]
    return np.stack(out) if out else np.asarray(frames).copy()


def corrupted_batches(
    batches: Iterable[np.ndarray],
    frame_ids: np.ndarray,
    draw: CorruptionDraw,
    *,
    seed: int,
    split: str,
) -> Iterator[np.ndarray]:
    """:func:`corrupt_batch` over consecutive batches of the frames ``frame_ids`` name."""
    a = 0
    for b in batches:
        n = len(b)
        sub = CorruptionDraw(draw.corruption[a : a + n], draw.severity[a : a + n])
        yield corrupt_batch(b, frame_ids[a : a + n], sub, seed=seed, split=split)
        a += n


def corrupted_features(
    dataset_root: Path,
    split: str,
    backbone: Any,
    *,
    seed: int = 0,
    batch: int = 64,
    progress: bool = True,
) -> tuple[np.ndarray, CorruptionDraw]:
    """Backbone features (n_frames, D) of every frame of ``split`` with its drawn
    corruption, and the draw; cached beside the clean features
    (``features/<backbone id>/<split>.corrupted-seed<seed>.npy``) and used again only
    for the same split content, backbone and seed."""
    from tqdm import tqdm

    from models.backbone.features import FEATURES_DIR, cached_features, split_fingerprint
    from sim.dataset import load_split

    root = Path(dataset_root)
    sp = load_split(root, split)
    ids = np.asarray(sp.labels["frame"]).astype(np.int64)
    draw = draw_corruptions(ids, seed=seed, split=split)
    key = {
        "version": 1,
        "backbone_id": str(backbone.id),
        "split": split,
        "split_fingerprint": split_fingerprint(sp),
        "frames": int(ids.size),
        "seed": int(seed),
    }

    def compute() -> np.ndarray:
        feats = []
        bar = tqdm(
            total=int(ids.size), desc=f"corrupted {split}", unit="frame", disable=not progress
        )
        batches = corrupted_batches(
            sp.frames.iter_batches(batch), ids, draw, seed=seed, split=split
        )
        for b in batches:
            feats.append(np.asarray(backbone.features(b), dtype=np.float32))
            bar.update(len(b))
        bar.close()
        if not feats:
            return np.zeros((0, backbone.feature_dim), np.float32)
        return np.concatenate(feats, axis=0)

    npy = root / FEATURES_DIR / str(backbone.id) / f"{split}.corrupted-seed{seed}.npy"
    return cached_features(npy, key, int(ids.size), compute), draw
