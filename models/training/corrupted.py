"""Corrupted copies of a split's frames: what a real camera does to an image.

Two uses, each with its own seed space:

- ``space="calibration"``: validation frames for fitting a calibrator (and choosing a
  gate) on frames that include camera corruption, drawn from all of
  :mod:`sim.corruptions`.
- ``space="randomization"``: camera-pipeline randomisation of the *training* frames
  (:func:`camera_randomized`), drawn from :data:`CAMERA_RANDOMIZATION` only, so that the
  benchmark's other corruptions stay unseen in training.

Each frame gets one corruption, drawn uniformly from the pool, at a severity drawn
uniformly from 1–5. Both draws and the corruption's own randomness are seeded by
``(seed, crc32(space + ":" + split), frame number)``: other seed spaces than the
corruption benchmark's ``(seed, crc32(split), frame)``, and the benchmark's test splits
are never used for fitting or training.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.inference.feature_set import FeatureSet, concat_feature_sets

__all__ = [
    "CAMERA_RANDOMIZATION",
    "CorruptionDraw",
    "camera_randomized",
    "corrupt_batch",
    "corrupted_batches",
    "corrupted_features",
    "draw_corruptions",
]


#: What camera-pipeline randomisation of the training frames draws from: the sensor and
#: image-pipeline effects (noise, compression, colour balance, exposure, motion blur,
#: resolution). The benchmark's other corruptions (shot noise, gamma, defocus,
#: vignetting, occlusion) are held out, to tell learning these from learning robustness.
CAMERA_RANDOMIZATION: tuple[str, ...] = (
    "jpeg",
    "gaussian_noise",
    "white_balance",
    "exposure",
    "motion_blur",
    "low_resolution",
)


@dataclass(frozen=True)
class CorruptionDraw:
    """Per frame: the corruption's index in ``sim.corruptions.CORRUPTIONS`` and its
    severity (1–5)."""

    corruption: np.ndarray
    severity: np.ndarray


#: Per seed space: the corruptions it draws from (None: all) and its cache file's stem.
SPACES: dict[str, tuple[tuple[str, ...] | None, str]] = {
    "calibration": (None, "corrupted"),
    "randomization": (CAMERA_RANDOMIZATION, "camera"),
}


def _space(space: str) -> tuple[tuple[str, ...] | None, str]:
    if space not in SPACES:
        raise ValueError(f"unknown seed space {space!r}; choose from {tuple(SPACES)}")
    return SPACES[space]


def _key(seed: int, split: str, space: str = "calibration") -> tuple[int, int]:
    _space(space)
    return int(seed), zlib.crc32(f"{space}:{split}".encode())


def draw_corruptions(
    frame_ids: np.ndarray,
    *,
    seed: int,
    split: str,
    names: tuple[str, ...] | None = None,
    space: str = "calibration",
) -> CorruptionDraw:
    """The corruption and severity of every frame (``names``: the corruptions to draw
    from, default all)."""
    from sim.corruptions import CORRUPTIONS, SEVERITIES

    pool = [CORRUPTIONS.index(n) for n in (names or CORRUPTIONS)]
    ids = np.asarray(frame_ids, dtype=np.int64).reshape(-1)
    c = np.empty(ids.size, dtype=np.int64)
    s = np.empty(ids.size, dtype=np.int64)
    key = _key(seed, split, space)
    for j, i in enumerate(ids.tolist()):
        rng = np.random.default_rng([*key, int(i), 1])
        c[j] = pool[int(rng.integers(len(pool)))]
        s[j] = int(rng.integers(1, len(SEVERITIES) + 1))
    return CorruptionDraw(corruption=c, severity=s)


def corrupt_batch(
    frames: np.ndarray,
    frame_ids: np.ndarray,
    draw: CorruptionDraw,
    *,
    seed: int,
    split: str,
    space: str = "calibration",
) -> np.ndarray:
    """``frames`` (N, H, W, 3) uint8, each with its drawn corruption."""
    from sim.corruptions import CORRUPTIONS, corrupt

    key = _key(seed, split, space)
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
    space: str = "calibration",
) -> Iterator[np.ndarray]:
    """:func:`corrupt_batch` over consecutive batches of the frames ``frame_ids`` name."""
    a = 0
    for b in batches:
        n = len(b)
        sub = CorruptionDraw(draw.corruption[a : a + n], draw.severity[a : a + n])
        yield corrupt_batch(b, frame_ids[a : a + n], sub, seed=seed, split=split, space=space)
        a += n


def corrupted_features(
    dataset_root: Path,
    split: str,
    backbone: Any,
    *,
    seed: int = 0,
    batch: int = 64,
    progress: bool = True,
    space: str = "calibration",
) -> tuple[np.ndarray, CorruptionDraw]:
    """Backbone features (n_frames, D) of every frame of ``split`` with its drawn
    corruption, and the draw; cached beside the clean features
    (``features/<backbone id>/<split>.corrupted-seed<seed>.npy``, or ``.camera-seed``
    for the randomisation space) and used again only for the same split content,
    backbone, seed and pool."""
    from tqdm import tqdm

    from models.backbone.features import FEATURES_DIR, cached_features, split_fingerprint
    from sim.dataset import load_split

    root = Path(dataset_root)
    sp = load_split(root, split)
    ids = np.asarray(sp.labels["frame"]).astype(np.int64)
    names, stem = _space(space)
    draw = draw_corruptions(ids, seed=seed, split=split, names=names, space=space)
    key: dict[str, Any] = {
        "version": 1,
        "backbone_id": str(backbone.id),
        "split": split,
        "split_fingerprint": split_fingerprint(sp),
        "frames": int(ids.size),
        "seed": int(seed),
    }
    if space != "calibration":  # the calibration caches written before keep their key
        key.update(space=space, corruptions=list(names or ()))

    def compute() -> np.ndarray:
        feats = []
        bar = tqdm(
            total=int(ids.size), desc=f"corrupted {split}", unit="frame", disable=not progress
        )
        batches = corrupted_batches(
            sp.frames.iter_batches(batch), ids, draw, seed=seed, split=split, space=space
        )
        for b in batches:
            feats.append(np.asarray(backbone.features(b), dtype=np.float32))
            bar.update(len(b))
        bar.close()
        if not feats:
            return np.zeros((0, backbone.feature_dim), np.float32)
        return np.concatenate(feats, axis=0)

    npy = root / FEATURES_DIR / str(backbone.id) / f"{split}.{stem}-seed{seed}.npy"
    return cached_features(npy, key, int(ids.size), compute), draw


def camera_randomized(
    fs: FeatureSet, dataset_root: Path, split: str, backbone: Any, *, seed: int = 0
) -> FeatureSet:
    """``fs`` (the clean features of ``split``) followed by a camera-randomised copy of
    every frame (:data:`CAMERA_RANDOMIZATION`, seed space ``randomization``): twice the
    frames and trials, the same labels. Heads with extra inputs are refused (the copy
    has image features only)."""
    if fs.extra_dim:
        raise ValueError("camera randomisation takes image features only, not extra inputs")
    xc, _ = corrupted_features(dataset_root, split, backbone, seed=seed, space="randomization")
    if xc.shape != fs.feats.shape:
        raise ValueError(
            f"randomised features {xc.shape} do not match the split's {fs.feats.shape}"
        )
    copy = FeatureSet(
        feats=xc,
        targets=fs.targets,
        trials=fs.trials,
        evident=fs.evident,
        class_names=fs.class_names,
    )
    return concat_feature_sets([fs, copy])
