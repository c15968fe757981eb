"""Feature-space density gate: does a frame look like the frames the head was trained on?

The calibration network maps the head's uncertainties to P(correct), but it only knows the
uncertainties of the images it was fitted on; a heavily compressed, noisy or over-exposed
camera frame can give a confident head and a confident p̂. The backbone features of such a
frame, however, lie away from those of the training images. :class:`FeatureDensity` is a
class-conditional Gaussian with one shared (tied) covariance on the backbone's pooled
features (the Mahalanobis detector of Lee et al. 2018; DDU, Mukhoti et al. 2021, fits the
same kind of density on a network's features):

* fit: per-class means μ_k of the training features and the pooled within-class
  covariance Σ, shrunk towards a multiple of the identity with the Ledoit–Wolf formula
  (1280 dimensions from a few thousand frames would otherwise give a singular Σ);
* score: the **feature distance** d(x) = min_k (x − μ_k)ᵀ Σ⁻¹ (x − μ_k) / D, the squared
  Mahalanobis distance to the nearest class mean per feature dimension (about 1 for a
  training frame);
* gate: a frame is *in distribution* when d(x) ≤ ``threshold`` and, where a
  ``min_norm`` is set, its feature vector is at least that long. The second test is
  there because heavy compression, blur or noise take the detail out of an image and
  with it the backbone's activations: their features shrink towards the class means,
  where the Gaussian finds them *typical* (JPEG quality 5 gives wrong frames a smaller
  distance than right ones), while their norm falls well below that of any training
  image. Both thresholds are chosen on held-out clean frames (:func:`choose_thresholds`:
  the norm floor at a low quantile, then the distance that lets a given share of the
  evident frames the head gets right pass both), never on corrupted ones.

Per frame it costs one (D × D) matrix–vector product (the whitening) and K distances.
Saved as ``density.npz`` in the run folder (:func:`save_density`, :func:`load_density`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_bytes_atomic

__all__ = [
    "DENSITY_FILE",
    "FeatureDensity",
    "choose_threshold",
    "choose_thresholds",
    "fit_density",
    "ledoit_wolf",
    "load_density",
    "save_density",
]

DENSITY_FILE = "density.npz"
_FORMAT = 1


@dataclass
class FeatureDensity:
    """Tied-covariance class-conditional Gaussian on features; see the module docstring.

    ``whiten`` (D, D) is W with Wᵀ W = Σ⁻¹; ``centres`` (K, D) the whitened class means
    W μ_k. ``threshold`` None: no gate chosen yet (every frame passes)."""

    whiten: np.ndarray
    centres: np.ndarray
    threshold: float | None = None
    info: dict[str, Any] = field(default_factory=dict)
    min_norm: float | None = None

    def __post_init__(self) -> None:
        self.whiten = np.ascontiguousarray(self.whiten, dtype=np.float32)
        self.centres = np.ascontiguousarray(self.centres, dtype=np.float32)
        d = self.whiten.shape[0]
        if self.whiten.ndim != 2 or self.whiten.shape != (d, d):
            raise ValueError(f"whiten must be square (D, D); got {self.whiten.shape}")
        if self.centres.ndim != 2 or self.centres.shape[1] != d:
            raise ValueError(f"centres must be (K, {d}); got {self.centres.shape}")
        if self.threshold is not None and not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f"threshold must be a positive number; got {self.threshold}")
        if self.min_norm is not None and not (np.isfinite(self.min_norm) and self.min_norm >= 0):
            raise ValueError(f"min_norm must be a number ≥ 0; got {self.min_norm}")

    @property
    def dim(self) -> int:
        return int(self.whiten.shape[0])

    def distance(self, feats: np.ndarray) -> np.ndarray:
        """(..., D) features → (...) feature distance (float64)."""
        x = np.asarray(feats, dtype=np.float32)
        if x.shape[-1] != self.dim:
            raise ValueError(f"features have {x.shape[-1]} dimensions; the density has {self.dim}")
        z = x @ self.whiten.T  # (..., D)
        d2 = ((z[..., None, :] - self.centres) ** 2).sum(axis=-1)  # (..., K)
        out: np.ndarray = d2.min(axis=-1).astype(np.float64) / self.dim
        return out

    def passes(
        self, distance: np.ndarray | float, norm: np.ndarray | float | None = None
    ) -> np.ndarray:
        """True where the distance (and the feature norm, when given and a floor is set)
        is within the gate; everything passes without a threshold."""
        d = np.asarray(distance, dtype=np.float64)
        out: np.ndarray = np.ones(d.shape, dtype=bool)
        if self.threshold is not None:
            out &= d <= self.threshold
        if self.min_norm is not None and norm is not None:
            out &= np.asarray(norm, dtype=np.float64) >= self.min_norm
        return out

    def gate(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., D) features → (feature distance, in distribution)."""
        d = self.distance(feats)
        n = np.linalg.norm(np.asarray(feats, dtype=np.float64), axis=-1)
        return d, self.passes(d, n)


def ledoit_wolf(x: np.ndarray) -> tuple[np.ndarray, float]:
    """The Ledoit–Wolf (2004) shrunk covariance of centred rows ``x`` (N, D) and its
    shrinkage: Σ = (1 − s) S + s m I with S = xᵀx / N and m = tr(S) / D."""
    x = np.asarray(x, dtype=np.float64)
    n, d = x.shape
    s = x.T @ x / n
    m = float(np.trace(s)) / d
    delta = float(((s - m * np.eye(d)) ** 2).sum())
    sq = (x**2).sum(axis=1)
    # Σ_i ||x_i x_iᵀ − S||²_F = Σ_i (||x_i||⁴ − 2 x_iᵀ S x_i) + N ||S||²_F
    beta_bar = float((sq**2).sum() - 2.0 * ((x @ s) * x).sum() + n * (s**2).sum()) / n**2
    shrink = 1.0 if delta <= 0 else min(max(beta_bar, 0.0), delta) / delta
    return (1.0 - shrink) * s + shrink * m * np.eye(d), shrink


def fit_density(feats: np.ndarray, labels: np.ndarray, num_classes: int) -> FeatureDensity:
    """Fit means and the shrunk tied covariance on (N, D) features with class ``labels``."""
    x = np.asarray(feats, dtype=np.float64)
    y = np.asarray(labels).astype(np.int64).reshape(-1)
    if x.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(
            f"fit_density wants feats (N, D) and labels (N,); got {x.shape}, {y.shape}"
        )
    if not np.isfinite(x).all():
        raise ValueError("features contain NaN or inf")
    if y.size and (y.min() < 0 or y.max() >= num_classes):
        raise ValueError(f"labels must lie in 0 … {num_classes - 1}")
    counts = np.bincount(y, minlength=num_classes)
    if (counts < 2).any():
        raise ValueError(
            f"every class needs at least 2 frames to fit the density; got {counts.tolist()}"
        )
    means = np.stack([x[y == k].mean(axis=0) for k in range(num_classes)])
    cov, shrink = ledoit_wolf(x - means[y])
    evals, evecs = np.linalg.eigh(cov)
    evals = np.maximum(evals, evals.max() * 1e-12)
    whiten = (evecs / np.sqrt(evals)).T  # W = Λ^-½ Vᵀ, so Wᵀ W = Σ⁻¹
    return FeatureDensity(
        whiten=whiten,
        centres=means @ whiten.T,
        info={"frames": int(y.size), "per_class": counts.tolist(), "shrinkage": shrink},
    )


def choose_threshold(distance: np.ndarray, keep: float) -> float:
    """The smallest threshold under which a share ``keep`` of ``distance`` passes (the
    ``keep`` quantile, taken on the held-out clean frames the gate must let through)."""
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must lie in (0, 1]; got {keep}")
    if d.size == 0 or not np.isfinite(d).all():
        raise ValueError("need finite distances of at least one frame to choose a threshold")
    return float(np.quantile(d, keep, method="higher"))


def choose_thresholds(
    distance: np.ndarray, norm: np.ndarray, keep: float, *, norm_share: float = 0.5
) -> tuple[float, float]:
    """(distance threshold, norm floor) under which a share ``keep`` of the frames pass
    both: the norm floor is the ``norm_share · (1 − keep)`` quantile of ``norm``, the
    distance threshold the smallest that then lets ``keep`` of all frames through."""
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    n = np.asarray(norm, dtype=np.float64).reshape(-1)
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must lie in (0, 1]; got {keep}")
    if d.size == 0 or d.shape != n.shape or not (np.isfinite(d).all() and np.isfinite(n).all()):
        raise ValueError("need finite distances and norms of the same frames to choose thresholds")
    floor = float(np.quantile(n, norm_share * (1.0 - keep), method="lower"))
    ok = np.sort(d[n >= floor])
    need = int(np.ceil(keep * d.size - 1e-9))
    if need > ok.size:  # ties at the floor: cannot keep more than pass it
        need = ok.size
    thr = float(ok[max(need, 1) - 1])
    return thr, floor


def save_density(run_dir: Path, density: FeatureDensity) -> Path:
    """Write ``density.npz`` into ``run_dir`` (atomically)."""
    import io

    buf = io.BytesIO()
    np.savez(
        buf,
        format=np.int64(_FORMAT),
        whiten=density.whiten,
        centres=density.centres,
        threshold=np.float64(np.nan if density.threshold is None else density.threshold),
        min_norm=np.float64(np.nan if density.min_norm is None else density.min_norm),
        info=np.asarray(json.dumps(density.info)),
    )
    path = Path(run_dir) / DENSITY_FILE
    write_bytes_atomic(path, buf.getvalue())
    return path


def load_density(path: Path) -> FeatureDensity:
    """Read a ``density.npz``; ``ValueError`` naming the file when it is not one."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            if int(z["format"]) != _FORMAT:
                raise ValueError(f"format {int(z['format'])}, this version reads {_FORMAT}")
            thr = float(z["threshold"])
            floor = float(z["min_norm"]) if "min_norm" in z else float("nan")
            return FeatureDensity(
                whiten=z["whiten"],
                centres=z["centres"],
                threshold=None if not np.isfinite(thr) else thr,
                info=json.loads(str(z["info"])),
                min_norm=None if not np.isfinite(floor) else floor,
            )
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is not a density file written by grasp ({e})") from e
