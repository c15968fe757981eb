"""Training the recognition heads on cached backbone features (paper Section IV-A/B).

* BMLP / MLP train on shuffled frames, batch 64.
* BGRU / GRU train on whole trials (sequences in time order), 64 trials per batch, padded to
  the longest trial of the batch; padded steps are masked out of the loss. Each sequence
  gets one dropout mask set for all its steps (variational dropout).
* Bayesian kinds use the aleatoric loss of eq. (6); baselines plain cross-entropy. Both add
  the l2 term λ Σ w² (λ = 1e-5) over kernels and biases (Keras-style coupled penalty).
* Adam (lr 1e-3). After every epoch the validation split is scored with one deterministic
  pass (dropout off, the usual weight-scaling approximation — fast enough to run every
  epoch); training stops when the validation cross-entropy has not improved for
  ``patience`` epochs and the best epoch's weights are kept.
* Inputs are standardised with the training set's per-dimension mean/std (stored in the
  head), so extra inputs such as the arm velocity can sit beside the backbone features.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from models.inference.feature_set import FeatureSet
from models.inference.heads import GRUHead, Head, HeadSpec, MLPHead, build_head
from models.inference.mc import torch_threads
from models.training.losses import aleatoric_loss, l2_penalty

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    model: str = "bmlp"
    epochs: int = 100
    patience: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    l2: float = 1e-5
    dropout: float = 0.1
    hidden: int = 128
    n_draws: int = 10  # Monte-Carlo draws of logit noise in eq. (6)
    seed: int = 0
    threads: int | None = 1  # torch intra-op threads while training (see mc.torch_threads)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TrainResult:
    head: Head
    best_epoch: int
    history: list[dict[str, float]] = field(default_factory=list)

    @property
    def best(self) -> dict[str, float]:
        return self.history[self.best_epoch - 1] if self.history else {}


def read_only_tensor(a: np.ndarray) -> torch.Tensor:
    """A tensor sharing ``a``'s memory, which may be read-only (a memory-mapped feature
    cache). Training only reads it, so torch's warning about non-writable arrays (which
    would otherwise print on every ``grasp train``) does not apply and is silenced here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.as_tensor(a)


def _set_input_stats(head: Head, feats: np.ndarray) -> None:
    # Computed in NumPy: cached features are read-only memory maps, which torch would
    # have to copy (and warns about). ddof=1 matches torch.std.
    x = np.asarray(feats, dtype=np.float32)
    mean = torch.from_numpy(np.ascontiguousarray(x.mean(axis=0)))
    std = torch.from_numpy(np.ascontiguousarray(x.std(axis=0, ddof=1)))
    head.set_input_stats(mean, std)


def _loss(head: Head, logits: Tensor, logvar: Tensor | None, y: Tensor, cfg: TrainConfig) -> Tensor:
    if head.spec.bayesian and logvar is not None:
        data = aleatoric_loss(logits, logvar, y, n_draws=cfg.n_draws)
    else:
        data = nn.functional.cross_entropy(logits, y)
    return data + l2_penalty(head, cfg.l2)


def _pad_trials(fs: FeatureSet, trial_ids: list[int]) -> tuple[Tensor, Tensor, Tensor]:
    """(B, L, D) features, (B, L) targets, (B, L) valid mask for the chosen trials."""
    trials = [fs.trials[i] for i in trial_ids]
    L = max(len(t) for t in trials)
    B, D = len(trials), fs.dim
    x = np.zeros((B, L, D), dtype=np.float32)
    y = np.zeros((B, L), dtype=np.int64)
    valid = np.zeros((B, L), dtype=bool)
    for b, idx in enumerate(trials):
        n = len(idx)
        x[b, :n] = fs.feats[idx]
        y[b, :n] = fs.targets[idx]
        valid[b, :n] = True
    return torch.as_tensor(x), torch.as_tensor(y), torch.as_tensor(valid)


#: (logits, log-variance or None, targets) → the loss of one batch.
LossFn = Callable[[Tensor, "Tensor | None", Tensor], Tensor]


def train_epoch(
    head: Head,
    train: FeatureSet,
    opt: torch.optim.Optimizer,
    rng: np.random.Generator,
    *,
    batch_size: int,
    loss: LossFn,
) -> float:
    """One pass of ``opt`` over ``train`` in an order drawn from ``rng``: whole trials
    (padded, the padding masked out) for a recurrent head, frames otherwise. ``loss`` maps
    (logits, log-variance or None, targets) to the batch's loss. Returns the mean loss."""
    head.train()
    losses = []
    if head.spec.recurrent:
        order = rng.permutation(len(train.trials))
        for s in range(0, len(order), batch_size):
            ids = [int(i) for i in order[s : s + batch_size]]
            x, y, valid = _pad_trials(train, ids)
            logits, logvar, _ = head(x)
            lv = logvar[valid] if logvar is not None else None
            step = loss(logits[valid], lv, y[valid])
            opt.zero_grad()
            step.backward()
            opt.step()
            losses.append(float(step.detach()))
    else:
        order = rng.permutation(len(train))
        xs, ys = read_only_tensor(train.feats), torch.as_tensor(train.targets)
        for s in range(0, len(order), batch_size):
            idx = torch.as_tensor(order[s : s + batch_size])
            logits, logvar = head(xs[idx])
            step = loss(logits, logvar, ys[idx])
            opt.zero_grad()
            step.backward()
            opt.step()
            losses.append(float(step.detach()))
    return float(np.mean(losses))


def deterministic_logits(head: Head, fs: FeatureSet, *, batch_trials: int = 64) -> np.ndarray:
    """One deterministic pass (dropout off) over a split: logits (N, C) in row order."""
    head.eval()
    out = np.zeros((len(fs), head.spec.num_classes), dtype=np.float32)
    with torch.no_grad():
        if isinstance(head, GRUHead):
            for s in range(0, len(fs.trials), batch_trials):
                ids = list(range(s, min(s + batch_trials, len(fs.trials))))
                x, _, _ = _pad_trials(fs, ids)
                logits, _, _ = head(x)
                for b, i in enumerate(ids):
                    n = len(fs.trials[i])
                    out[fs.trials[i]] = logits[b, :n].numpy()
        elif isinstance(head, MLPHead):
            for s in range(0, len(fs), 4096):
                logits, _ = head(read_only_tensor(fs.feats[s : s + 4096]))
                out[s : s + 4096] = logits.numpy()
    return out


def score(head: Head, fs: FeatureSet) -> dict[str, float]:
    """Deterministic-pass cross-entropy and accuracy (all frames and evident frames)."""
    logits = deterministic_logits(head, fs)
    lt = torch.as_tensor(logits)
    ce = float(nn.functional.cross_entropy(lt, torch.as_tensor(fs.targets)))
    pred = logits.argmax(axis=1)
    res = {"ce": ce, "accuracy": float((pred == fs.targets).mean())}
    if fs.evident is not None and fs.evident.any():
        res["accuracy_evident"] = float((pred[fs.evident] == fs.targets[fs.evident]).mean())
    return res


def train_head(
    cfg: TrainConfig,
    train: FeatureSet,
    val: FeatureSet,
    *,
    num_classes: int | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train a head of kind ``cfg.model`` with early stopping on ``val``."""
    with torch_threads(cfg.threads):
        return _train_head(cfg, train, val, num_classes=num_classes, progress=progress)


def _train_head(
    cfg: TrainConfig,
    train: FeatureSet,
    val: FeatureSet,
    *,
    num_classes: int | None,
    progress: bool,
) -> TrainResult:
    if len(train) == 0 or len(val) == 0:
        raise ValueError(f"empty split: {len(train)} training and {len(val)} validation frames")
    if train.dim != val.dim:
        raise ValueError(f"train features have {train.dim} dims, validation {val.dim}")
    k = num_classes or max(len(train.class_names), int(train.targets.max()) + 1)
    spec = HeadSpec(
        kind=cfg.model, in_dim=train.dim, num_classes=k, hidden=cfg.hidden, dropout=cfg.dropout
    )
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    head = build_head(spec)
    _set_input_stats(head, train.feats)
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    history: list[dict[str, float]] = []
    best_ce, best_epoch, best_state, bad = math.inf, 0, None, 0
    bar = tqdm(
        range(1, cfg.epochs + 1), desc=f"train {cfg.model}", unit="epoch", disable=not progress
    )
    for epoch in bar:
        train_loss = train_epoch(
            head,
            train,
            opt,
            rng,
            batch_size=cfg.batch_size,
            loss=lambda logits, logvar, y: _loss(head, logits, logvar, y, cfg),
        )
        v = score(head, val)
        row = {"epoch": float(epoch), "train_loss": train_loss}
        row.update({f"val_{k2}": v2 for k2, v2 in v.items()})
        history.append(row)
        bar.set_postfix(loss=f"{row['train_loss']:.3f}", val_acc=f"{v['accuracy']:.3f}")
        if v["ce"] < best_ce - 1e-5:
            best_ce, best_epoch, bad = v["ce"], epoch, 0
            best_state = {kk: vv.clone() for kk, vv in head.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                log.info("early stop at epoch %d (best %d)", epoch, best_epoch)
                break
    if best_state is not None:
        head.load_state_dict(best_state)
    head.eval()
    return TrainResult(head=head, best_epoch=best_epoch, history=history)
