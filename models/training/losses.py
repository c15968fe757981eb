"""Training losses: the aleatoric classification loss of eq. (6) and the l2 penalty.

Eq. (6) (Kendall & Gal 2017): the logits are corrupted with Gaussian noise whose scale σ
comes from the log σ² head, ẑ_k = z + σ·ε_k with ε_k ~ N(0, I), and the likelihood of the
true class c is averaged over K Monte-Carlo draws:

    L = −log (1/K) Σ_k softmax(ẑ_k)_c
      = −( logsumexp_k [ẑ_{k,c} − logsumexp_{c'} ẑ_{k,c'}] − log K )

Both logsumexps keep it stable for any logit size. With σ → 0 every draw equals z and L is
the ordinary cross-entropy. The noise is reparameterised, so the σ head gets gradients.

The l2 term matches Keras ``l2(1e-5)`` on kernels *and* biases: ``λ Σ w²`` added to the
batch loss (coupled weight decay, not AdamW's decoupled one).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def aleatoric_loss(
    logits: Tensor,
    logvar: Tensor,
    target: Tensor,
    *,
    n_draws: int = 10,
    generator: torch.Generator | None = None,
    reduction: str = "mean",
) -> Tensor:
    """Eq. (6) for logits (N, C), log σ² (N,) and integer targets (N,).

    ``reduction``: "mean", "sum" or "none" (per-row losses).
    """
    if logits.ndim != 2 or logvar.shape != logits.shape[:1] or target.shape != logits.shape[:1]:
        raise ValueError(
            f"aleatoric_loss wants logits (N, C), logvar (N,), target (N,); got "
            f"{tuple(logits.shape)}, {tuple(logvar.shape)}, {tuple(target.shape)}"
        )
    if n_draws < 1:
        raise ValueError(f"n_draws must be ≥ 1; got {n_draws}")
    sigma = torch.exp(0.5 * logvar)[None, :, None]  # (1, N, 1)
    eps = torch.randn(
        (n_draws, *logits.shape), generator=generator, dtype=logits.dtype, device=logits.device
    )
    z = logits[None] + sigma * eps  # (K, N, C)
    log_softmax = z - torch.logsumexp(z, dim=-1, keepdim=True)
    idx = target.long()[None, :, None].expand(n_draws, -1, 1)
    log_p_true = log_softmax.gather(-1, idx).squeeze(-1)  # (K, N)
    per_row = -(torch.logsumexp(log_p_true, dim=0) - math.log(n_draws))
    return _reduce(per_row, reduction)


def _reduce(x: Tensor, reduction: str) -> Tensor:
    if reduction == "mean":
        return x.mean()
    if reduction == "sum":
        return x.sum()
    if reduction == "none":
        return x
    raise ValueError(f"reduction must be 'mean', 'sum' or 'none'; got {reduction!r}")


def l2_penalty(module: nn.Module, weight: float) -> Tensor:
    """``weight · Σ p²`` over every trainable parameter (kernels and biases)."""
    total = torch.zeros(())
    for p in module.parameters():
        if p.requires_grad:
            total = total + p.pow(2).sum()
    return weight * total
