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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from core.errors import UserError
from models.catalog import EXTRA_INPUTS
from models.heads import GRUHead, Head, HeadSpec, MLPHead, build_head
from models.losses import aleatoric_loss, l2_penalty
from models.mc import torch_threads

log = logging.getLogger(__name__)


@dataclass
class FeatureSet:
    """Per-frame features of one split with the labels training needs.

    ``trials`` holds one index array per trial (rows of ``feats``, in time order).
    ``evident`` marks frames on evident segments (None when the split has no such label).
    """

    feats: np.ndarray
    targets: np.ndarray
    trials: list[np.ndarray]
    evident: np.ndarray | None = None
    class_names: tuple[str, ...] = ()
    extra_names: tuple[str, ...] = ()
    extra_dim: int = 0

    def __post_init__(self) -> None:
        self.feats = np.ascontiguousarray(self.feats, dtype=np.float32)
        self.targets = np.asarray(self.targets, dtype=np.int64).reshape(-1)
        if self.feats.ndim != 2 or self.feats.shape[0] != self.targets.shape[0]:
            raise ValueError(
                f"features (N, D) and targets (N,) disagree: {self.feats.shape}, "
                f"{self.targets.shape}"
            )
        if self.evident is not None:
            self.evident = np.asarray(self.evident, dtype=bool).reshape(-1)
        self.trials = [np.asarray(t, dtype=np.int64) for t in self.trials]

    def __len__(self) -> int:
        return int(self.feats.shape[0])

    @property
    def dim(self) -> int:
        return int(self.feats.shape[1])

    def with_extra(self, names: tuple[str, ...], extra: np.ndarray) -> FeatureSet:
        """A copy with ``extra`` (N, E) concatenated to the features."""
        extra = np.asarray(extra, dtype=np.float32).reshape(len(self), -1)
        return FeatureSet(
            feats=np.concatenate([self.feats, extra], axis=1),
            targets=self.targets,
            trials=self.trials,
            evident=self.evident,
            class_names=self.class_names,
            extra_names=tuple(names),
            extra_dim=self.extra_dim + int(extra.shape[1]),
        )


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
                logits, _ = head(torch.as_tensor(fs.feats[s : s + 4096]))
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
        head.train()
        losses = []
        if spec.recurrent:
            order = rng.permutation(len(train.trials))
            for s in range(0, len(order), cfg.batch_size):
                ids = [int(i) for i in order[s : s + cfg.batch_size]]
                x, y, valid = _pad_trials(train, ids)
                logits, logvar, _ = head(x)
                lv = logvar[valid] if logvar is not None else None
                loss = _loss(head, logits[valid], lv, y[valid], cfg)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
        else:
            order = rng.permutation(len(train))
            xs, ys = torch.as_tensor(train.feats), torch.as_tensor(train.targets)
            for s in range(0, len(order), cfg.batch_size):
                idx = torch.as_tensor(order[s : s + cfg.batch_size])
                logits, logvar = head(xs[idx])
                loss = _loss(head, logits, logvar, ys[idx], cfg)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
        v = score(head, val)
        row = {"epoch": float(epoch), "train_loss": float(np.mean(losses))}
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


# --- loading splits -------------------------------------------------------------------


def _column(labels: Any, *names: str) -> np.ndarray | None:
    """A label column by the first name present (dict, structured array or DataFrame)."""
    for n in names:
        try:
            col = labels[n]
        except (KeyError, ValueError, IndexError, TypeError):
            continue
        return np.asarray(col)
    return None


def _trial_indices(split: Any, trial_col: np.ndarray | None, n: int) -> list[np.ndarray]:
    """One index array per trial, in time order.

    Uses ``split.trials()`` when the split has it (``sim.dataset.Split`` yields
    ``(trial id, slice)``); otherwise groups rows by the trial id column.
    """
    trials_fn = getattr(split, "trials", None)
    if callable(trials_fn):
        out = []
        for t in trials_fn():
            rows = t[1] if isinstance(t, tuple) and len(t) == 2 else t
            if isinstance(rows, slice):
                out.append(np.arange(*rows.indices(n)))
            else:
                out.append(np.asarray(rows, dtype=np.int64))
        return out
    if trial_col is None:
        raise ValueError("split has neither .trials() nor a trial id column")
    return [np.flatnonzero(trial_col == t) for t in np.unique(trial_col)]


def _class_names(root: Path, split: Any) -> tuple[str, ...]:
    names = getattr(split, "class_names", None)
    if not names:
        try:
            from sim.dataset import read_manifest

            names = read_manifest(root).get("class_names")
        except (ImportError, OSError, ValueError, UserError):
            names = None
    return tuple(str(c) for c in names) if names else ()


def load_feature_set(
    root: Path,
    split_name: str,
    *,
    backbone: Any,
    extra: tuple[str, ...] = (),
    progress: bool = True,
) -> FeatureSet:
    """Backbone features (cached by ``models.features``) and labels of one dataset split.

    ``extra=("velocity",)`` appends the camera (arm) velocity ``vel_x, vel_y, vel_z``.
    Frames of undefined targets keep the label −1.
    """
    from models.features import extract_features
    from sim.dataset import load_split

    root = Path(root)
    split = load_split(root, split_name)
    labels = split.labels
    feats = np.asarray(
        extract_features(root, split_name, backbone, progress=progress), dtype=np.float32
    )
    targets = _column(labels, "target", "target_id", "label")
    if targets is None:
        raise UserError(f"split {split_name!r} in {root} has no target column")
    if len(targets) != len(feats):
        raise UserError(
            f"split {split_name!r} in {root}: {len(targets)} labels but {len(feats)} feature "
            "rows; re-extract the features (grasp features --force)"
        )
    evident = _column(labels, "evident")
    trials = _trial_indices(split, _column(labels, "trial", "trial_id"), len(targets))
    fs = FeatureSet(
        feats=feats,
        targets=targets.astype(np.int64),
        trials=trials,
        evident=evident,
        class_names=_class_names(root, split),
    )
    for name in extra:
        if name not in EXTRA_INPUTS:
            raise UserError(f"unknown extra input {name!r}; choose from {', '.join(EXTRA_INPUTS)}")
        col = _velocity(labels)
        if col is None:
            raise UserError(f"split {split_name!r} in {root} has no arm velocity labels")
        fs = fs.with_extra((*fs.extra_names, name), col)
    return fs


def _velocity(labels: Any) -> np.ndarray | None:
    parts = [_column(labels, f"vel_{a}", f"velocity_{a}") for a in "xyz"]
    if all(p is not None for p in parts):
        return np.stack([np.asarray(p, dtype=np.float32) for p in parts if p is not None], axis=1)
    v = _column(labels, "velocity")
    if v is not None:
        return np.asarray(v, dtype=np.float32).reshape(len(v), -1)
    return None


def extra_from_meta(names: tuple[str, ...], meta: dict[str, object], dim: int) -> np.ndarray:
    """Extra inputs for a live frame from ``Frame.meta`` (e.g. ``meta["velocity"]``)."""
    parts = []
    for n in names:
        if n not in meta:
            raise ValueError(
                f"this model needs frame.meta[{n!r}] (trained with --extra {n}); the frame has "
                f"{sorted(meta)}"
            )
        parts.append(np.asarray(meta[n], dtype=np.float32).reshape(-1))
    out = np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
    if out.shape[0] != dim:
        raise ValueError(f"extra inputs {names} have {out.shape[0]} values, the model needs {dim}")
    return out
