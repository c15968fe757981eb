import math

import pytest
import torch

from models.inference.heads import HeadSpec, build_head
from models.training.losses import aleatoric_loss, l2_penalty


def test_tends_to_cross_entropy_as_sigma_vanishes() -> None:
    torch.manual_seed(0)
    logits = torch.randn(16, 5) * 3
    y = torch.randint(0, 5, (16,))
    ce = torch.nn.functional.cross_entropy(logits, y)
    small = aleatoric_loss(logits, torch.full((16,), -30.0), y, n_draws=8)
    torch.testing.assert_close(small, ce, atol=1e-5, rtol=1e-5)


def test_noise_raises_loss_of_confident_right_answers() -> None:
    logits = torch.tensor([[8.0, 0.0, 0.0]])
    y = torch.tensor([0])
    g = torch.Generator().manual_seed(0)
    low = aleatoric_loss(logits, torch.tensor([-20.0]), y, n_draws=200, generator=g)
    high = aleatoric_loss(logits, torch.tensor([4.0]), y, n_draws=200, generator=g)
    assert high > low


def test_sigma_head_gets_gradients() -> None:
    torch.manual_seed(0)
    head = build_head(HeadSpec("bmlp", in_dim=6, num_classes=3))
    logits, logvar = head(torch.randn(32, 6))
    assert logvar is not None
    loss = aleatoric_loss(logits, logvar, torch.randint(0, 3, (32,)))
    loss.backward()
    assert head.logvar is not None and head.logvar.weight.grad is not None
    assert float(head.logvar.weight.grad.abs().sum()) > 0


def test_stable_for_huge_logits() -> None:
    logits = torch.tensor([[1e4, -1e4], [-1e4, 1e4]])
    loss = aleatoric_loss(logits, torch.zeros(2), torch.tensor([0, 0]), n_draws=4)
    assert math.isfinite(float(loss)) and float(loss) > 1e3


def test_shape_errors_and_reductions() -> None:
    logits = torch.zeros(3, 2)
    with pytest.raises(ValueError, match="aleatoric_loss"):
        aleatoric_loss(logits, torch.zeros(2), torch.zeros(3, dtype=torch.long))
    per_row = aleatoric_loss(
        logits, torch.zeros(3), torch.zeros(3, dtype=torch.long), reduction="none"
    )
    assert per_row.shape == (3,)
    torch.testing.assert_close(per_row, torch.full((3,), math.log(2)), atol=0.3, rtol=0)


def test_l2_covers_kernels_and_biases() -> None:
    head = build_head(HeadSpec("mlp", in_dim=2, num_classes=2, hidden=3))
    with torch.no_grad():
        for p in head.parameters():
            p.fill_(1.0)
    n = sum(p.numel() for p in head.parameters())
    assert float(l2_penalty(head, 1e-5).detach()) == pytest.approx(1e-5 * n)
