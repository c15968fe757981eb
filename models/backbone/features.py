"""Backbone features extracted once per dataset split and cached on disk.

Layout::

    <root>/features/<backbone.id>/<split>.npy    float32 (n_frames, 1280), frame order
    <root>/features/<backbone.id>/<split>.json   what made it: backbone id, split hash, n

The ``.npy`` is written under a temporary name and renamed when complete; the ``.json`` is
written after it, and a cache entry is used only when both exist and agree with the split
(its content hash from ``split.json`` — or, for splits without one, the frame count plus a
hash of the first and last frames and the labels — the backbone id, the frame count and the
array's shape and dtype). Anything else is recomputed, so an interrupted extraction or a
regenerated split never feeds stale features to training.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Sized
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from core.atomic import write_json_atomic
from core.errors import UserError

log = logging.getLogger(__name__)

FEATURES_DIR = "features"
FORMAT_VERSION = 1


class FrameSource(Sized, Protocol):
    def __getitem__(self, index: Any) -> np.ndarray: ...

    def iter_batches(self, batch: int) -> Iterator[np.ndarray]: ...


class SplitLike(Protocol):
    """What extraction needs of a split (``sim.dataset.Split`` has it)."""

    @property
    def frames(self) -> FrameSource: ...

    @property
    def labels(self) -> Any: ...


class FeatureBackbone(Protocol):
    @property
    def id(self) -> str: ...

    @property
    def feature_dim(self) -> int: ...

    def features(self, rgb_batch: np.ndarray) -> np.ndarray: ...


SplitLoader = Callable[[Path, str], SplitLike]


def _default_loader(root: Path, name: str) -> SplitLike:
    from sim.dataset import load_split

    return load_split(root, name)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def cache_paths(dataset_root: Path, split: str, backbone_id: str) -> tuple[Path, Path]:
    folder = Path(dataset_root) / FEATURES_DIR / backbone_id
    return folder / f"{split}.npy", folder / f"{split}.json"


def split_fingerprint(split: SplitLike) -> str:
    """The split's content hash (``split.json``), else a cheap hash of what identifies it."""
    info = getattr(split, "info", None)
    if isinstance(info, dict) and isinstance(info.get("hash"), str):
        return "split:" + str(info["hash"])
    h = hashlib.sha256()
    n = len(split.frames)
    h.update(str(n).encode())
    if n:
        for i in (0, n - 1):
            f = np.ascontiguousarray(split.frames[i])
            h.update(str(f.shape).encode())
            h.update(f.tobytes())
    labels = split.labels
    items = sorted(labels.items()) if isinstance(labels, dict) else [("labels", labels)]
    for k, v in items:
        a = np.ascontiguousarray(np.asarray(v))
        h.update(str(k).encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    return "frames:" + h.hexdigest()


def cached_features(
    npy: Path, key: dict[str, Any], frames: int, compute: Callable[[], np.ndarray]
) -> np.ndarray:
    """Features (``frames``, D) kept in ``npy`` with ``key`` beside it (the same name,
    ``.json``): read back when the key matches and the row count is right, otherwise
    computed by ``compute`` and written (the array atomically, then its key), so an
    interrupted write is never read as a finished one."""
    meta = npy.with_suffix(".json")
    if npy.is_file() and meta.is_file():
        try:
            if json.loads(meta.read_text()) == key:
                x = np.load(npy)
                if x.shape[0] == frames:
                    return np.asarray(x, dtype=np.float32)
        except (OSError, ValueError):
            pass
    x = compute()
    npy.parent.mkdir(parents=True, exist_ok=True)
    tmp = npy.with_name(npy.name + ".partial.npy")
    np.save(tmp, x)
    os.replace(tmp, npy)
    write_json_atomic(meta, key)
    return x


def _cached(npy: Path, meta_path: Path, expect: dict[str, Any]) -> np.ndarray | None:
    if not (npy.is_file() and meta_path.is_file()):
        return None
    try:
        meta = json.loads(meta_path.read_text())
        arr = np.load(npy, mmap_mode="r")
    except (OSError, ValueError, json.JSONDecodeError) as e:
        log.warning("ignoring unreadable feature cache %s (%s)", npy, e)
        return None
    if any(meta.get(k) != v for k, v in expect.items()):
        log.info("feature cache %s is stale; recomputing", npy)
        return None
    if arr.dtype != np.float32 or arr.shape != (expect["frames"], expect["feature_dim"]):
        log.warning("feature cache %s has shape %s %s; recomputing", npy, arr.shape, arr.dtype)
        return None
    return arr


#: Seconds between progress checkpoints of a long extraction.
CHECKPOINT_S = 10.0


def _partial_paths(npy: Path) -> tuple[Path, Path]:
    return npy.with_name(npy.name + ".partial"), npy.with_name(npy.name + ".partial.json")


def _resume_point(
    partial: Path, progress_path: Path, expect: dict[str, Any], shape: tuple[int, int]
) -> int:
    """Frames already extracted into ``partial`` for ``expect`` (0: start afresh)."""
    if not (partial.is_file() and progress_path.is_file()):
        return 0
    try:
        rec = json.loads(progress_path.read_text())
        done = int(rec.pop("done"))
        arr = np.load(partial, mmap_mode="r")
    except (OSError, ValueError, KeyError, TypeError):
        return 0
    if rec != expect or arr.shape != shape or arr.dtype != np.float32 or not 0 < done <= shape[0]:
        return 0
    return done


def extract_features(
    dataset_root: Path,
    split: str,
    backbone: FeatureBackbone,
    *,
    batch: int = 64,
    progress: bool = True,
    force: bool = False,
    loader: SplitLoader | None = None,
) -> np.ndarray:
    """Features (n_frames, feature_dim) float32 of ``split``, from the cache when valid.

    The array returned is memory-mapped read-only from the cache file. ``force``
    recomputes even a valid cache. ``loader`` opens the split (default
    ``sim.dataset.load_split``).
    """
    if batch < 1:
        raise UserError(f"batch {batch} must be >= 1")
    root = Path(dataset_root)
    sp = (loader or _default_loader)(root, split)
    n = len(sp.frames)
    expect = {
        "version": FORMAT_VERSION,
        "backbone_id": backbone.id,
        "split": split,
        "split_fingerprint": split_fingerprint(sp),
        "frames": n,
        "feature_dim": int(backbone.feature_dim),
    }
    npy, meta_path = cache_paths(root, split, backbone.id)
    if not force:
        hit = _cached(npy, meta_path, expect)
        if hit is not None:
            log.info("features of %s/%s from cache %s", root, split, npy)
            return hit
    npy.parent.mkdir(parents=True, exist_ok=True)
    # The array grows in ``<split>.npy.partial`` beside the cache and is renamed into place
    # only when complete; a sidecar that matches ``expect`` describes any complete array
    # written for ``expect``, so an old valid cache stays valid until the new one replaces
    # it. Progress is checkpointed (``.partial.json``: frames done, after a flush), so an
    # interrupted extraction of a long split resumes where it stopped.
    t0 = time.perf_counter()
    partial, progress_path = _partial_paths(npy)
    shape = (n, int(backbone.feature_dim))
    done = _resume_point(partial, progress_path, expect, shape) if not force else 0
    if done == 0:
        progress_path.unlink(missing_ok=True)
        out = np.lib.format.open_memmap(partial, mode="w+", dtype=np.float32, shape=shape)
    else:
        out = np.lib.format.open_memmap(partial, mode="r+")
        log.info("resuming features of %s/%s at frame %d of %d", root, split, done, n)
    bar = tqdm(total=n, initial=done, desc=f"features {split}", unit="frame", disable=not progress)
    last_checkpoint = time.perf_counter()
    with contextlib.closing(bar):
        frames_of = sp.frames
        batches = (
            frames_of.iter_batches(batch)
            if done == 0
            else (frames_of[s : min(s + batch, n)] for s in range(done, n, batch))
        )
        for frames in batches:
            f = backbone.features(np.asarray(frames))
            if f.shape != (len(frames), backbone.feature_dim):
                raise RuntimeError(f"backbone returned features of shape {f.shape}")
            out[done : done + len(frames)] = f
            done += len(frames)
            bar.update(len(frames))
            if time.perf_counter() - last_checkpoint >= CHECKPOINT_S:
                out.flush()
                write_json_atomic(progress_path, {**expect, "done": done})
                last_checkpoint = time.perf_counter()
    if done != n:
        raise RuntimeError(f"split {split} yielded {done} frames, expected {n}")
    out.flush()
    del out
    with open(partial, "rb") as fh:
        os.fsync(fh.fileno())
    os.chmod(partial, 0o666 & ~_umask())
    os.replace(partial, npy)
    progress_path.unlink(missing_ok=True)
    seconds = time.perf_counter() - t0
    write_json_atomic(meta_path, {**expect, "seconds": round(seconds, 2)})
    log.info("extracted %d features of %s/%s in %.1f s", n, root, split, seconds)
    return np.load(npy, mmap_mode="r")


def dataset_splits(root: Path) -> list[str]:
    """The split names the dataset manifest lists (UserError without a manifest)."""
    from sim.dataset import read_manifest

    manifest = read_manifest(root)
    splits = manifest.get("splits") or {}
    return list(splits)
