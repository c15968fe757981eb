import numpy as np
import pytest
import torch

from models.inference.heads import (
    GRUHead,
    HeadSpec,
    MLPHead,
    VariationalGRUCell,
    build_head,
    sample_masks,
)
from models.inference.mc import MCSampler


def test_gru_cell_matches_torch_gru_cell() -> None:
    torch.manual_seed(0)
    ref = torch.nn.GRUCell(6, 5)
    cell = VariationalGRUCell(6, 5)
    cell.load_state_dict(ref.state_dict())
    x, h = torch.randn(3, 6), torch.randn(3, 5)
    torch.testing.assert_close(cell(x, h), ref(x, h))


def test_heads_have_paper_shapes() -> None:
    bmlp = build_head(HeadSpec("bmlp", in_dim=20, num_classes=4))
    assert isinstance(bmlp, MLPHead)
    assert bmlp.fc1.out_features == 128 and bmlp.fc2.out_features == 128
    assert bmlp.cls.out_features == 4 and bmlp.logvar is not None
    assert bmlp.logvar.out_features == 1
    mlp = build_head(HeadSpec("mlp", in_dim=20, num_classes=4))
    assert mlp.logvar is None
    bgru = build_head(HeadSpec("bgru", in_dim=20, num_classes=4))
    assert isinstance(bgru, GRUHead) and bgru.gru.hidden_size == 128


def test_bad_spec_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown head kind"):
        HeadSpec("cnn", in_dim=3, num_classes=2)
    with pytest.raises(ValueError, match="dropout"):
        HeadSpec("bmlp", in_dim=3, num_classes=2, dropout=1.0)


def test_masks_are_scaled_bernoulli() -> None:
    spec = HeadSpec("bmlp", in_dim=3, num_classes=2, hidden=64)
    g = torch.Generator().manual_seed(0)
    m = sample_masks(spec, 500, generator=g)[0]
    vals = np.unique(m.numpy())
    np.testing.assert_allclose(vals, [0.0, 1 / 0.9], rtol=1e-6)
    assert abs(float((m == 0).float().mean()) - 0.1) < 0.01


def test_training_mode_drops_and_eval_is_deterministic() -> None:
    torch.manual_seed(0)
    head = build_head(HeadSpec("bmlp", in_dim=8, num_classes=3))
    x = torch.randn(4, 8)
    head.train()
    a, _ = head(x)
    b, _ = head(x)
    assert not torch.allclose(a, b)
    head.eval()
    c, _ = head(x)
    d, _ = head(x)
    torch.testing.assert_close(c, d)


def test_gru_sequence_equals_stepwise_with_fixed_masks() -> None:
    torch.manual_seed(1)
    spec = HeadSpec("bgru", in_dim=8, num_classes=3, hidden=16)
    head = build_head(spec)
    assert isinstance(head, GRUHead)
    head.eval()
    x = torch.randn(2, 7, 8)
    masks = sample_masks(spec, 2)
    logits, _, h_last = head(x, masks)
    h = head.init_state(2)
    for t in range(7):
        lg, _, h = head(x[:, t : t + 1], masks, h0=h)
        torch.testing.assert_close(lg[:, 0], logits[:, t])
    torch.testing.assert_close(h, h_last)


def test_variational_masks_fixed_within_trial_and_differ_across_samples() -> None:
    torch.manual_seed(0)
    head = build_head(HeadSpec("bgru", in_dim=8, num_classes=3, hidden=128))
    s = MCSampler(head, T=20, seed=0)
    s.start_trial(0)
    assert s.masks is not None
    before = [m.copy() for m in s.masks]
    for x in np.random.default_rng(0).normal(size=(5, 8)):
        s.step(x)
    for a, b in zip(before, s.masks, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.shape == (20, 128)
        # every sample has its own mask
        assert len({row.tobytes() for row in a}) == 20
    s.start_trial(1)
    assert not np.array_equal(before[0], s.masks[0])
