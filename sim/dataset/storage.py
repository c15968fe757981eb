"""Frames and labels as stored: JPEG or raw shards, and the content hash of a split."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.jpeg import encode_jpeg


def encode_frames(frames: np.ndarray, storage: str, quality: int) -> list[bytes] | np.ndarray:
    """Frames as stored: a list of JPEG byte strings, or the raw array."""
    if storage == "jpeg":
        return [encode_jpeg(f, quality) for f in frames]
    return frames


class _ShardWriter:
    """Collects frames into shards of at most ``shard_frames`` and hashes their payload."""

    def __init__(self, folder: Path, storage: str, shard_frames: int, quality: int) -> None:
        if storage not in ("jpeg", "raw"):
            raise ValueError(f"storage must be 'jpeg' or 'raw'; got {storage!r}")
        self.folder, self.storage = folder, storage
        self.shard_frames, self.quality = shard_frames, quality
        self.hash = hashlib.sha256()
        self.shards: list[dict[str, Any]] = []
        self._buf: list[Any] = []
        self.bytes_written = 0

    def add(self, payload: Sequence[bytes] | np.ndarray) -> None:
        """Add encoded frames (see :func:`encode_frames`)."""
        for f in payload:
            if self.storage == "jpeg":
                assert isinstance(f, bytes)
                self.hash.update(f)
            else:
                self.hash.update(np.ascontiguousarray(f).tobytes())
            self._buf.append(f)
            if len(self._buf) >= self.shard_frames:
                self._flush()

    def _flush(self) -> None:
        if not self._buf:
            return
        name = f"frames-{len(self.shards):05d}"
        if self.storage == "jpeg":
            sizes = np.array([len(b) for b in self._buf], dtype=np.int64)
            offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            data = np.frombuffer(b"".join(self._buf), dtype=np.uint8)
            name += ".npz"
            np.savez(self.folder / name, data=data, offsets=offsets)
        else:
            name += ".npy"
            np.save(self.folder / name, np.stack(self._buf))
        self.bytes_written += (self.folder / name).stat().st_size
        self.shards.append({"file": name, "frames": len(self._buf)})
        self._buf = []

    def close(self) -> list[dict[str, Any]]:
        self._flush()
        return self.shards


def _hash_labels(h: Any, labels: dict[str, np.ndarray]) -> None:
    for key in sorted(labels):
        a = np.ascontiguousarray(labels[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
