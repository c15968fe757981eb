"""Reading a dataset: its manifest, and each split's frames (lazily) and label table."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from core.jpeg import decode_jpeg
from sim.dataset.format import LABELS, MANIFEST, SPLIT_INFO


def read_manifest(root: Path | str) -> dict[str, Any]:
    """The manifest of the dataset in ``root``; UserError when there is none."""
    path = Path(root) / MANIFEST
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"no dataset in {root}: {MANIFEST} is missing") from None
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"cannot read {path}: {e}") from None
    return data


class FrameStore:
    """Lazy, indexable access to the frames of a split (uint8 H×W×3 each)."""

    def __init__(self, folder: Path, shards: list[dict[str, Any]], storage: str) -> None:
        self.folder, self.storage = folder, storage
        self._files = [str(s["file"]) for s in shards]
        counts = [int(s["frames"]) for s in shards]
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._cache: dict[int, Any] = {}

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _shard(self, k: int) -> Any:
        got = self._cache.get(k)
        if got is None:
            path = self.folder / self._files[k]
            if self.storage == "raw":
                got = np.load(path, mmap_mode="r")
            else:
                with np.load(path) as z:
                    got = (z["data"], z["offsets"])
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = got
        return got

    def _one(self, i: int) -> np.ndarray:
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for {n} frames")
        k = int(np.searchsorted(self._starts, i, side="right") - 1)
        j = i - int(self._starts[k])
        sh = self._shard(k)
        if self.storage == "raw":
            return np.asarray(sh[j])
        data, offsets = sh
        return decode_jpeg(data[offsets[j] : offsets[j + 1]])

    def __getitem__(self, index: int | slice | Sequence[int] | np.ndarray) -> np.ndarray:
        if isinstance(index, int | np.integer):
            return self._one(int(index))
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if self.storage == "raw" and step == 1 and stop > start:
                return self._raw_range(start, stop)
            idx: Sequence[int] | np.ndarray = range(start, stop, step)
        else:
            idx = index
        items = [self._one(int(i)) for i in idx]
        if not items:
            return np.empty((0, 0, 0, 3), dtype=np.uint8)
        return np.stack(items)

    def _raw_range(self, start: int, stop: int) -> np.ndarray:
        """Frames start..stop-1 of raw shards, copied shard slice by shard slice."""
        parts = []
        k = int(np.searchsorted(self._starts, start, side="right") - 1)
        while start < stop:
            base, end = int(self._starts[k]), int(self._starts[k + 1])
            hi = min(stop, end)
            parts.append(np.asarray(self._shard(k)[start - base : hi - base]))
            start, k = hi, k + 1
        return np.concatenate(parts) if len(parts) > 1 else np.array(parts[0])

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self._one(i)

    def iter_batches(
        self, batch: int, indices: Sequence[int] | np.ndarray | None = None
    ) -> Iterator[np.ndarray]:
        """Stacks of up to ``batch`` frames, in order (all frames or the given indices)."""
        if batch < 1:
            raise ValueError("batch must be >= 1")
        if indices is None:
            for s in range(0, len(self), batch):
                yield self[s : min(s + batch, len(self))]
            return
        idx = np.asarray(indices)
        for s in range(0, len(idx), batch):
            yield self[idx[s : s + batch]]


@dataclass
class Split:
    """One split: frames, the label table (column name → array) and its ``split.json``."""

    name: str
    root: Path
    info: dict[str, Any]
    frames: FrameStore
    labels: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.frames)

    def trials(self) -> Iterator[tuple[int, slice]]:
        """(trial index, frame range) per trial, in time order."""
        trial = self.labels["trial"]
        if len(trial) == 0:
            return
        cuts = np.flatnonzero(np.diff(trial)) + 1
        starts = np.concatenate([[0], cuts])
        stops = np.concatenate([cuts, [len(trial)]])
        for a, b in zip(starts, stops, strict=True):
            yield int(trial[a]), slice(int(a), int(b))


def load_split(root: Path | str, name: str) -> Split:
    """Open split ``name`` of the dataset in ``root``; UserError when it is missing."""
    folder = Path(root) / name
    info_path = folder / SPLIT_INFO
    if not info_path.is_file():
        raise UserError(
            f"split {name!r} is not in {root} (or is incomplete); generate it with "
            f"`grasp sim dataset --out {root} --splits {name}`"
        )
    info: dict[str, Any] = json.loads(info_path.read_text())
    with np.load(folder / LABELS) as z:
        labels = {k: z[k] for k in z.files}
    frames = FrameStore(folder, info["shards"], info["storage"])
    return Split(name=name, root=Path(root), info=info, frames=frames, labels=labels)
