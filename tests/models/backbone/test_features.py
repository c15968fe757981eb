import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.backbone.features import cache_paths, extract_features, split_fingerprint


class FakeFrames:
    def __init__(self, frames):
        self.data = frames
        self.reads = 0

    def __len__(self):
        return len(self.data)

    def __getitem__(self, i):
        return self.data[i]

    def iter_batches(self, batch):
        for s in range(0, len(self.data), batch):
            self.reads += 1
            yield self.data[s : s + batch]


class FakeSplit:
    def __init__(self, n=10, seed=0):
        rng = np.random.default_rng(seed)
        self.frames = FakeFrames(rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8))
        self.labels = {"target": np.arange(n) % 3}


class FakeBackbone:
    """Deterministic 'features': per-channel means, tiled to feature_dim."""

    feature_dim = 16

    def __init__(self, id="abc123", fail_after=None):
        self.id = id
        self.calls = 0
        self.fail_after = fail_after

    def features(self, rgb):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("backbone crashed")
        m = rgb.reshape(len(rgb), -1, 3).mean(1).astype(np.float32)
        return np.tile(m, (1, 6))[:, : self.feature_dim]


def _loader(splits):
    return lambda root, name: splits[name]


def test_extract_then_reuse(tmp_path):
    splits = {"train": FakeSplit(10)}
    bb = FakeBackbone()
    f = extract_features(tmp_path, "train", bb, batch=4, progress=False, loader=_loader(splits))
    assert f.shape == (10, 16) and f.dtype == np.float32
    np.testing.assert_allclose(f, bb.features(splits["train"].frames.data))
    npy, meta = cache_paths(tmp_path, "train", "abc123")
    assert npy == tmp_path / "features" / "abc123" / "train.npy" and meta.is_file()
    assert json.loads(meta.read_text())["frames"] == 10
    calls = bb.calls
    g = extract_features(tmp_path, "train", bb, batch=4, progress=False, loader=_loader(splits))
    assert bb.calls == calls  # served from the cache
    np.testing.assert_array_equal(f, g)


def test_recomputed_when_split_or_backbone_changes(tmp_path):
    bb = FakeBackbone()
    extract_features(tmp_path, "val", bb, progress=False, loader=_loader({"val": FakeSplit(6, 0)}))
    calls = bb.calls
    changed = {"val": FakeSplit(6, seed=1)}  # regenerated split, same size
    f = extract_features(tmp_path, "val", bb, progress=False, loader=_loader(changed))
    assert bb.calls > calls
    np.testing.assert_allclose(f, bb.features(changed["val"].frames.data))
    other = FakeBackbone(id="def456")
    extract_features(tmp_path, "val", other, progress=False, loader=_loader(changed))
    assert other.calls > 0
    assert (tmp_path / "features" / "def456" / "val.npy").is_file()


def test_corrupt_cache_is_recomputed(tmp_path):
    splits = {"s": FakeSplit(5)}
    bb = FakeBackbone()
    extract_features(tmp_path, "s", bb, progress=False, loader=_loader(splits))
    npy, _ = cache_paths(tmp_path, "s", bb.id)
    npy.write_bytes(b"garbage")
    f = extract_features(tmp_path, "s", bb, progress=False, loader=_loader(splits))
    assert f.shape == (5, 16)


def test_interrupted_extraction_leaves_no_cache(tmp_path):
    splits = {"train": FakeSplit(12)}
    bad = FakeBackbone(fail_after=1)
    with pytest.raises(RuntimeError, match="crashed"):
        extract_features(tmp_path, "train", bad, batch=4, progress=False, loader=_loader(splits))
    folder = tmp_path / "features" / bad.id
    # No cache and no sidecar; at most the partial array, which nothing reads as a cache.
    assert {p.name for p in folder.iterdir()} <= {"train.npy.partial"}
    good = FakeBackbone()
    f = extract_features(tmp_path, "train", good, batch=4, progress=False, loader=_loader(splits))
    assert f.shape == (12, 16)


def test_failed_forced_recompute_keeps_valid_cache(tmp_path):
    splits = {"train": FakeSplit(8)}
    bb = FakeBackbone()
    first = np.array(
        extract_features(tmp_path, "train", bb, progress=False, loader=_loader(splits))
    )
    bad = FakeBackbone(fail_after=0)
    with pytest.raises(RuntimeError):
        extract_features(tmp_path, "train", bad, force=True, progress=False, loader=_loader(splits))
    again = extract_features(tmp_path, "train", bb, progress=False, loader=_loader(splits))
    np.testing.assert_array_equal(first, again)


def test_fingerprint_prefers_split_hash():
    s = FakeSplit(4)
    a = split_fingerprint(s)
    assert a.startswith("frames:") and a == split_fingerprint(FakeSplit(4))
    s.info = {"hash": "deadbeef"}
    assert split_fingerprint(s) == "split:deadbeef"


def _write_raw_split(root, name, n, seed):
    """A split in sim.dataset's on-disk layout (raw shard), written by hand."""
    folder = root / name
    folder.mkdir(parents=True)
    frames = np.random.default_rng(seed).integers(0, 256, (n, 32, 32, 3), dtype=np.uint8)
    np.save(folder / "frames-00000.npy", frames)
    np.savez(folder / "labels.npz", trial=np.zeros(n, np.int64), target=np.arange(n) % 4)
    info = {
        "name": name,
        "storage": "raw",
        "frames": n,
        "shards": [{"file": "frames-00000.npy", "frames": n}],
        "hash": f"hash-{name}-{seed}",
    }
    (folder / "split.json").write_text(json.dumps(info))
    return frames


def test_cli_extract_on_a_dataset_folder(tmp_path, monkeypatch, capsys):
    import torch

    from grasp.cli import main
    from models.backbone.extractor import Backbone
    from models.backbone.mobilenetv2 import mobilenet_v2
    from models.backbone.weights import save_checkpoint

    monkeypatch.setenv("GRASP_CACHE_DIR", str(tmp_path / "cache"))
    root = tmp_path / "data"
    frames = _write_raw_split(root, "train", 5, 0)
    _write_raw_split(root, "val", 3, 1)
    (root / "manifest.json").write_text(json.dumps({"splits": {"train": {}, "val": {}}}))
    torch.manual_seed(0)
    ck = tmp_path / "bb.pt"
    save_checkpoint(ck, mobilenet_v2(num_classes=2).state_dict(), input_size=32, half=False)
    argv = ["features", "extract", "--data", str(root), "--backbone", str(ck), "--no-progress"]
    assert main([*argv, "--runtime", "torch"]) == 0
    out = capsys.readouterr().out
    assert "train: 5 × 1280" in out and "val: 3 × 1280" in out
    bb = Backbone.load(ck, runtime="torch")
    cached = np.load(root / "features" / bb.id / "train.npy")
    np.testing.assert_allclose(cached, bb.features(frames), atol=1e-5, rtol=1e-5)
    # Bad input: a folder that is not a dataset.
    assert main(["features", "extract", "--data", str(tmp_path / "nope")]) == 2


def test_interrupted_extraction_resumes_where_it_stopped(tmp_path, monkeypatch):
    import models.backbone.features as mf

    monkeypatch.setattr(mf, "CHECKPOINT_S", 0.0)  # checkpoint after every batch
    splits = {"train": FakeSplit(20)}
    reference = np.array(
        extract_features(
            tmp_path / "ref",
            "train",
            FakeBackbone(),
            batch=4,
            progress=False,
            loader=_loader(splits),
        )
    )
    bad = FakeBackbone(fail_after=3)  # three batches (12 frames) done, then a crash
    with pytest.raises(RuntimeError, match="crashed"):
        extract_features(tmp_path, "train", bad, batch=4, progress=False, loader=_loader(splits))
    folder = tmp_path / "features" / bad.id
    assert json.loads((folder / "train.npy.partial.json").read_text())["done"] == 12
    assert not (folder / "train.npy").exists()
    good = FakeBackbone()
    got = extract_features(tmp_path, "train", good, batch=4, progress=False, loader=_loader(splits))
    assert good.calls == 2  # only frames 12..19
    np.testing.assert_array_equal(np.asarray(got), reference)
    assert {p.name for p in folder.iterdir()} == {"train.npy", "train.json"}
    # A partial made for other frames (another split content) is not resumed.
    bad2 = FakeBackbone(id="zzz", fail_after=2)
    with pytest.raises(RuntimeError):
        extract_features(tmp_path, "train", bad2, batch=4, progress=False, loader=_loader(splits))
    changed = {"train": FakeSplit(20, seed=5)}
    fresh = FakeBackbone(id="zzz")
    extract_features(tmp_path, "train", fresh, batch=4, progress=False, loader=_loader(changed))
    assert fresh.calls == 5


def test_cached_features_are_read_back_only_for_the_same_key_and_rows(tmp_path: Path) -> None:
    from models.backbone.features import cached_features

    calls: list[int] = []

    def compute(n: int, value: float) -> Any:
        def run() -> np.ndarray:
            calls.append(n)
            return np.full((n, 3), value, np.float32)

        return run

    npy = tmp_path / "features" / "bb" / "val.every2.npy"
    key = {"version": 1, "split": "val", "every": 2}
    first = cached_features(npy, key, 4, compute(4, 1.0))
    assert first.shape == (4, 3) and calls == [4] and npy.is_file()
    assert not list(npy.parent.glob("*.partial.npy"))
    again = cached_features(npy, key, 4, compute(4, 2.0))
    np.testing.assert_array_equal(again, first)  # read back, not computed
    assert calls == [4]
    other = cached_features(npy, {**key, "every": 3}, 4, compute(4, 3.0))
    assert calls == [4, 4] and float(other[0, 0]) == 3.0  # another key: computed again
    rows = cached_features(npy, {**key, "every": 3}, 5, compute(5, 4.0))
    assert calls == [4, 4, 5] and rows.shape == (5, 3)  # the wrong row count: computed
    npy.with_suffix(".json").write_text("{not json")
    assert float(cached_features(npy, key, 4, compute(4, 5.0))[0, 0]) == 5.0
