import json

import numpy as np
import pytest
import torch

from core.errors import UserError
from models.backbone.pretrain import PretrainConfig, augment, pretrain, sidecar_path, split_indices
from models.backbone.weights import load_checkpoint


def fake_sampler(n, seed, size):
    """Two classes that differ in colour, so even one step can learn something."""
    rng = np.random.default_rng(seed)
    labels = np.arange(n) % 2
    images = rng.integers(0, 60, (n, size, size, 3), dtype=np.uint8)
    images[labels == 1, ..., 0] += 150
    return images, labels, ["mug", "bottle"]


MICRO = PretrainConfig(seed=3, images=8, epochs=1, size=32, batch=6, threads=1)


def test_micro_run_writes_checkpoint_sidecar_and_card(tmp_path):
    out = tmp_path / "ck" / "backbone.pt"
    card = tmp_path / "ck" / "BACKBONE_CARD.md"
    rec = pretrain(
        out, MICRO, sampler=fake_sampler, card=card, command="grasp pretrain x", progress=False
    )
    ck = load_checkpoint(out)
    assert ck.class_names == ("mug", "bottle") and ck.input_size == 32 and ck.normalize is None
    assert ck.meta["seed"] == 3 and ck.meta["source"] == "pretrain"
    side = json.loads(sidecar_path(out).read_text())
    assert side["digest"] == ck.digest == rec["digest"]
    assert side["data"]["train_images"] + side["data"]["val_images"] == 8
    assert len(side["history"]) == 1 and 0.0 <= side["val_acc"] <= 1.0
    text = card.read_text()
    assert "grasp pretrain x" in text and "Seed 3" in text and "mug, bottle" in text


def test_seeded_determinism(tmp_path):
    a = pretrain(tmp_path / "a.pt", MICRO, sampler=fake_sampler, progress=False)
    b = pretrain(tmp_path / "b.pt", MICRO, sampler=fake_sampler, progress=False)
    assert a["digest"] == b["digest"]
    other = PretrainConfig(**{**MICRO.__dict__, "seed": 4})
    c = pretrain(tmp_path / "c.pt", other, sampler=fake_sampler, progress=False)
    assert c["digest"] != a["digest"]


def test_existing_output_not_replaced(tmp_path):
    out = tmp_path / "backbone.pt"
    out.write_bytes(b"old")
    with pytest.raises(UserError, match="--overwrite"):
        pretrain(out, MICRO, sampler=fake_sampler, progress=False)
    assert out.read_bytes() == b"old"


def test_bad_config_and_sampler_output(tmp_path):
    with pytest.raises(UserError, match="--epochs"):
        pretrain(tmp_path / "x.pt", PretrainConfig(epochs=0), sampler=fake_sampler)

    def wrong_size(n, seed, size):
        imgs, labels, names = fake_sampler(n, seed, size)
        return imgs[:, :-1], labels, names

    with pytest.raises(UserError, match="shape"):
        pretrain(tmp_path / "x.pt", MICRO, sampler=wrong_size, progress=False)
    assert not (tmp_path / "x.pt").exists()


def test_augment_keeps_shape_range_and_is_seeded():
    x = torch.rand(4, 3, 32, 32)
    a = augment(x, torch.Generator().manual_seed(0))
    b = augment(x, torch.Generator().manual_seed(0))
    assert a.shape == x.shape and float(a.min()) >= 0.0 and float(a.max()) <= 1.0
    assert torch.equal(a, b) and not torch.equal(a, x)


def test_split_is_disjoint_and_covers():
    tr, va = split_indices(50, 0.1, seed=1)
    assert len(va) == 5 and len(set(tr) | set(va)) == 50 and not set(tr) & set(va)


def test_stop_after_ends_early_within_the_full_schedule(tmp_path):
    cfg = PretrainConfig(seed=1, images=8, epochs=3, size=32, batch=6, threads=1, stop_after=1)
    rec = pretrain(
        tmp_path / "s.pt", cfg, sampler=fake_sampler, card=tmp_path / "c.md", progress=False
    )
    assert len(rec["history"]) == 1 and rec["stopped_early"]
    assert "Stopped after epoch 1 of the 3-epoch schedule" in (tmp_path / "c.md").read_text()
    with pytest.raises(UserError, match="--stop-after"):
        pretrain(tmp_path / "t.pt", PretrainConfig(epochs=2, stop_after=3), sampler=fake_sampler)
