"""Probability calibration network (paper Sections II-D and IV-B).

Φ: (predictive entropy, mutual information, data uncertainty) → P(prediction correct), a
network 3 → 32 → 64 → 1 (ReLU, ReLU, sigmoid), trained with binary cross-entropy on
validation-set frames labelled 1 (the head's prediction was right) or 0 (wrong).

The three inputs live on very different scales (entropy up to log K, MI often ~1e-3, σ²
anywhere), so the network standardises them with the training frames' mean and std
(stored as buffers, part of the saved calibrator). Without it the tiny MI column barely
moves the first layer and training needs many more epochs.

The sigmoid is computed from a logit, and BCE uses ``binary_cross_entropy_with_logits``
(stable); the output is clipped to [1e-6, 1 − 1e-6] so it always lies strictly inside
(0, 1), as a probability used against a threshold should.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from models.inference.mc import torch_threads
from models.metrics.classification import calibration_errors

log = logging.getLogger(__name__)

CALIBRATOR_INPUTS: tuple[str, ...] = ("entropy", "mutual_info", "data_uncertainty")
_EPS = 1e-6


class Calibrator(nn.Module):
    """3 → 32 → 64 → 1 with input standardisation; ``forward`` gives probabilities."""

    input_mean: Tensor
    input_std: Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("input_mean", torch.zeros(3))
        self.register_buffer("input_std", torch.ones(3))
        self.fc1 = nn.Linear(3, 32)
        self.fc2 = nn.Linear(32, 64)
        self.fc3 = nn.Linear(64, 1)

    def logit(self, u: Tensor) -> Tensor:
        z = (u - self.input_mean) / self.input_std
        z = torch.relu(self.fc1(z))
        z = torch.relu(self.fc2(z))
        return self.fc3(z).squeeze(-1)

    def forward(self, u: Tensor) -> Tensor:
        return torch.sigmoid(self.logit(u)).clamp(_EPS, 1.0 - _EPS)


class FastCalibrator:
    """NumPy copy of a :class:`Calibrator` for the per-frame path."""

    def __init__(self, cal: Calibrator) -> None:
        sd = {k: v.detach().cpu().to(torch.float64).numpy() for k, v in cal.state_dict().items()}
        self.mean = sd["input_mean"]
        self.std = sd["input_std"]
        self.w = [sd[f"fc{i}.weight"].T.copy() for i in (1, 2, 3)]
        self.b = [sd[f"fc{i}.bias"] for i in (1, 2, 3)]

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """(..., 3) uncertainties → (...) probabilities in (0, 1)."""
        z = (np.asarray(u, dtype=np.float64) - self.mean) / self.std
        z = np.maximum(z @ self.w[0] + self.b[0], 0.0)
        z = np.maximum(z @ self.w[1] + self.b[1], 0.0)
        logit = (z @ self.w[2] + self.b[2])[..., 0]
        p = 0.5 * (1.0 + np.tanh(0.5 * logit))
        out: np.ndarray = np.clip(p, _EPS, 1.0 - _EPS)
        return out


def cap_at_head(p_calibrated: np.ndarray | float, max_p: np.ndarray | float) -> np.ndarray:
    """The calibrated probability, never above the head's own max p*: the network was
    fitted on the uncertainties of other images, and on an image unlike them it can say
    0.82 where the head itself gives its answer 0.55."""
    out: np.ndarray = np.minimum(np.asarray(p_calibrated, dtype=np.float64), max_p)
    return out


@dataclass(frozen=True, slots=True)
class CalibrationReport:
    n_frames: int
    accuracy: float  # fraction of correct predictions among the frames
    bce: float  # final BCE on the held-out part of the frames
    ece_raw: float  # ECE (models.metrics.classification, 10 bins) of max p* on all frames
    ece_calibrated: float  # ECE of the calibrator's output on all frames
    epochs: int

    def to_dict(self) -> dict[str, float | int]:
        return {
            "n_frames": self.n_frames,
            "accuracy": self.accuracy,
            "bce": self.bce,
            "ece_raw": self.ece_raw,
            "ece_calibrated": self.ece_calibrated,
            "epochs": self.epochs,
        }


def fit_calibrator(
    uncertainties: np.ndarray,
    correct: np.ndarray,
    *,
    raw_confidence: np.ndarray | None = None,
    epochs: int = 200,
    patience: int = 20,
    batch_size: int = 64,
    lr: float = 1e-3,
    holdout: float = 0.2,
    seed: int = 0,
    progress: bool = False,
    threads: int | None = 1,
) -> tuple[Calibrator, CalibrationReport]:
    """Train a :class:`Calibrator` on (N, 3) uncertainties and (N,) 0/1 correctness.

    A random ``holdout`` fraction of the frames is kept aside for early stopping (best
    held-out BCE, ``patience`` epochs). ``raw_confidence`` (max p*) only feeds the report.
    ``threads``: torch intra-op threads while fitting (see ``models.inference.mc.torch_threads``).
    """
    with torch_threads(threads):
        return _fit(
            uncertainties,
            correct,
            raw_confidence,
            epochs,
            patience,
            batch_size,
            lr,
            holdout,
            seed,
            progress,
        )


def _fit(
    uncertainties: np.ndarray,
    correct: np.ndarray,
    raw_confidence: np.ndarray | None,
    epochs: int,
    patience: int,
    batch_size: int,
    lr: float,
    holdout: float,
    seed: int,
    progress: bool,
) -> tuple[Calibrator, CalibrationReport]:
    u = np.asarray(uncertainties, dtype=np.float32)
    y = np.asarray(correct, dtype=np.float32).reshape(-1)
    if u.ndim != 2 or u.shape[1] != 3 or u.shape[0] != y.shape[0]:
        raise ValueError(
            f"fit_calibrator wants uncertainties (N, 3) and correct (N,); got {u.shape}, {y.shape}"
        )
    if u.shape[0] < 2:
        raise ValueError(f"need at least 2 frames to fit a calibrator; got {u.shape[0]}")
    if not np.isfinite(u).all():
        raise ValueError("uncertainties contain NaN or inf")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(y))
    n_hold = max(1, round(holdout * len(y))) if len(y) >= 10 else 0
    hold, fit = order[:n_hold], order[n_hold:]
    cal = Calibrator()
    mean = u[fit].mean(axis=0)
    std = u[fit].std(axis=0)
    cal.input_mean.copy_(torch.as_tensor(mean))
    cal.input_std.copy_(torch.as_tensor(np.where(std > 1e-8, std, 1.0)))
    opt = torch.optim.Adam(cal.parameters(), lr=lr)
    uf, yf = torch.as_tensor(u[fit]), torch.as_tensor(y[fit])
    uh, yh = torch.as_tensor(u[hold]), torch.as_tensor(y[hold])
    lossf = nn.functional.binary_cross_entropy_with_logits
    best, best_state, bad, ran = float("inf"), None, 0, 0
    bar = tqdm(range(epochs), desc="calibrate", unit="epoch", disable=not progress)
    for _epoch in bar:
        ran += 1
        cal.train()
        perm = torch.randperm(len(yf))
        for i in range(0, len(yf), batch_size):
            idx = perm[i : i + batch_size]
            opt.zero_grad()
            loss = lossf(cal.logit(uf[idx]), yf[idx])
            loss.backward()
            opt.step()
        cal.eval()
        with torch.no_grad():
            ev_u, ev_y = (uh, yh) if n_hold else (uf, yf)
            val = float(lossf(cal.logit(ev_u), ev_y))
        bar.set_postfix(bce=f"{val:.4f}")
        if val < best - 1e-6:
            best, bad = val, 0
            best_state = {k: v.clone() for k, v in cal.state_dict().items()}
        else:
            bad += 1
            if bad >= patience:
                break
    if best_state is not None:
        cal.load_state_dict(best_state)
    cal.eval()
    with torch.no_grad():
        p_cal = cal(torch.as_tensor(u)).numpy()
    raw = raw_confidence if raw_confidence is not None else np.full(len(y), y.mean())
    report = CalibrationReport(
        n_frames=len(y),
        accuracy=float(y.mean()),
        bce=best,
        ece_raw=calibration_errors(raw, y)[0],
        ece_calibrated=calibration_errors(p_cal, y)[0],
        epochs=ran,
    )
    log.info(
        "calibrator: %d frames, accuracy %.3f, ECE %.4f → %.4f",
        report.n_frames,
        report.accuracy,
        report.ece_raw,
        report.ece_calibrated,
    )
    return cal, report
