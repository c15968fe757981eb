"""The streaming recognizer: backbone features → T-sample head → measures → calibration.

``load_recognizer(run_dir)`` builds a :class:`BayesianRecognizer` from a run folder made
by ``grasp train`` (and ``grasp calibrate``). Per frame:

1. backbone (``Backbone.timed_features``: preprocess + MobileNetV2);
2. head: T = 100 MC-dropout samples in one batched pass (:class:`models.inference.mc.MCSampler`) —
   BMLP with fresh masks each frame, BGRU with T hidden states and per-sample masks fixed
   from ``reset()`` to the next ``reset()``; the baselines one deterministic pass;
3. p* (eq. 7), entropy (eq. 8), mutual information (eq. 9), data uncertainty (mean σ²);
4. calibration network → ``p_calibrated`` (baselines: max softmax; a Bayesian run that has
   not been calibrated yet also falls back to max p*, with a warning), capped at max p*:
   the calibrated probability that ``target`` is right is never above the head's own
   probability of it (a network fitted on other images can otherwise say 0.82 where the
   head says 0.55);
5. with a ``density.npz`` in the run: the feature distance of the backbone features to
   the training features and whether it is within the gate (``in_distribution``).

Masks are seeded with ``(seed, trial index)``, where the trial index counts ``reset()``
calls (the first trial is 0; a ``step`` before any ``reset`` starts trial 0). Offline
evaluation (:meth:`BayesianRecognizer.evaluate_trials`) numbers the trials of a split
0, 1, 2, … in the order given, so it equals a fresh recognizer that is ``reset()`` before
each trial and stepped through its frames (to ``models.inference.mc.FAST_PATH_ATOL`` and
``FAST_PATH_RTOL``; tested).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from core.errors import UserError
from core.frame import Frame
from models.inference.calibration import FastCalibrator, cap_at_head
from models.inference.checkpoint import CheckpointError, Run, load_run
from models.inference.estimate import Estimate
from models.inference.feature_set import FeatureSet, extra_from_meta
from models.inference.mc import MCSampler
from models.inference.uncertainty import Measures, summarize

log = logging.getLogger(__name__)

MIN_FRAME_SIDE = 8


class FeatureExtractor(Protocol):
    """What the recognizer needs of a backbone (``models.backbone.extractor.Backbone`` has it)."""

    @property
    def input_size(self) -> int: ...

    @property
    def feature_dim(self) -> int: ...

    def features(self, rgb_batch: np.ndarray) -> np.ndarray: ...

    def timed_features(self, rgb: np.ndarray) -> tuple[np.ndarray, dict[str, float]]: ...


@dataclass(frozen=True)
class SplitEvaluation:
    """Per-frame results over a split, rows in the split's frame order."""

    probs: np.ndarray  # (N, C) p*
    target: np.ndarray  # (N,) predicted class
    entropy: np.ndarray
    mutual_info: np.ndarray
    data_uncertainty: np.ndarray
    p_calibrated: np.ndarray
    #: (N,) feature distance (NaN without a density) and whether it is within the gate
    feature_distance: np.ndarray | None = None
    in_distribution: np.ndarray | None = None

    def uncertainties(self) -> np.ndarray:
        """(N, 3) calibrator inputs: entropy, mutual information, data uncertainty."""
        return np.stack([self.entropy, self.mutual_info, self.data_uncertainty], axis=1)

    @property
    def confidence(self) -> np.ndarray:
        """max p* per frame."""
        out: np.ndarray = self.probs.max(axis=1)
        return out


class BayesianRecognizer:
    """Implements ``models.inference.estimate.Recognizer`` for every head kind."""

    def __init__(
        self,
        run: Run,
        *,
        backbone: FeatureExtractor | None = None,
        T: int = 100,
        seed: int = 0,
        warn_uncalibrated: bool = True,
    ) -> None:
        self.run = run
        self.config = run.config
        self.backbone = backbone
        self.sampler = MCSampler(run.head, T=T, seed=seed)
        self.calibrator = FastCalibrator(run.calibrator) if run.calibrator is not None else None
        self.density = run.density
        if self.config.head.bayesian and self.calibrator is None and warn_uncalibrated:
            log.warning(
                "run %s has no calibrator; p_calibrated falls back to max p* "
                "(run grasp calibrate first)",
                run.dir,
            )
        self._trial = 0
        self._started = False
        self._frames = 0

    # ------------------------------------------------------------ Recognizer API
    @property
    def class_names(self) -> tuple[str, ...]:
        return self.config.class_names

    @property
    def model_name(self) -> str:
        return self.config.kind

    @property
    def T(self) -> int:
        return self.sampler.T

    def reset(self, trial: int | None = None) -> None:
        """Start a new reach: fresh recurrent states and (BGRU) masks for the next trial,
        or for trial number ``trial`` (replaying a recording: the estimates it holds name
        their trial)."""
        if trial is not None:
            if trial < 0:
                raise UserError(f"trial must be ≥ 0; got {trial}")
            self._trial = int(trial)
        self.sampler.start_trial(self._trial)
        self._trial += 1
        self._started = True
        self._frames = 0

    def step(self, frame: Frame) -> Estimate:
        if not isinstance(frame, Frame):
            raise UserError(f"step() needs a core.Frame; got {type(frame).__name__}")
        if self.backbone is None:
            raise UserError("this recognizer has no backbone; use step_features() or pass one")
        _check_frame(frame.rgb)
        t0 = time.perf_counter()
        feats, lat = self.backbone.timed_features(frame.rgb)
        extra = None
        if self.config.extra:
            try:
                extra = extra_from_meta(self.config.extra, frame.meta, self.config.extra_dim)
            except ValueError as e:
                raise UserError(str(e)) from e
        return self.step_features(
            np.asarray(feats).reshape(-1),
            extra,
            frame_index=frame.index,
            latency=dict(lat),
            t_start=t0,
        )

    def step_features(
        self,
        feats: np.ndarray,
        extra: np.ndarray | None = None,
        *,
        frame_index: int | None = None,
        latency: dict[str, float] | None = None,
        t_start: float | None = None,
    ) -> Estimate:
        """One frame from backbone features (feature_dim,) (+ extra inputs)."""
        t0 = time.perf_counter() if t_start is None else t_start
        x = self._input(feats, extra)
        if not self._started:
            self.reset()
        th = time.perf_counter()
        sample_probs, logvar = self.sampler.step(x)
        m = summarize(sample_probs, logvar)
        tc = time.perf_counter()
        p_cal = float(self._calibrate(m)[()])
        tg = time.perf_counter()
        distance, familiar = self._gate(x[: self.config.feature_dim])
        te = time.perf_counter()
        lat = dict(latency or {})
        lat["head"] = (tc - th) * 1e3
        lat["calibration"] = (tg - tc) * 1e3
        if self.density is not None:
            lat["density"] = (te - tg) * 1e3
        lat["total"] = (te - t0) * 1e3
        probs = m.probs
        target = int(np.argmax(probs))
        index = self._frames if frame_index is None else frame_index
        step = self._frames
        self._frames += 1
        return Estimate(
            probs=tuple(float(p) for p in probs),
            target=target,
            target_name=self.class_names[target],
            entropy=float(m.entropy),
            mutual_info=float(m.mutual_info),
            data_uncertainty=float(m.data_uncertainty),
            p_calibrated=p_cal,
            model=self.model_name,
            frame_index=int(index),
            latency_ms=lat,
            trial=self._trial - 1,
            trial_step=step,
            feature_distance=float(distance[()]),
            in_distribution=bool(familiar[()]),
        )

    # ------------------------------------------------------------ offline evaluation
    def evaluate_trials(
        self, feats: np.ndarray, trials: list[np.ndarray], *, progress: bool = False
    ) -> SplitEvaluation:
        """Batch evaluation of a split: features (N, in_dim) and one index array per trial
        (time order). Trial i uses the masks of the i-th ``reset()``."""
        feats = np.asarray(feats, dtype=np.float32)
        if feats.ndim != 2 or feats.shape[1] != self.config.head.in_dim:
            raise UserError(
                f"features have shape {feats.shape}; run {self.run.dir} needs "
                f"(N, {self.config.head.in_dim})"
            )
        n, k = feats.shape[0], self.config.head.num_classes
        probs = np.full((n, k), np.nan)
        ent, mi, du, pc = (np.full(n, np.nan) for _ in range(4))
        bar = tqdm(trials, desc=f"evaluate {self.model_name}", unit="trial", disable=not progress)
        for i, idx in enumerate(bar):
            if len(idx) == 0:
                continue
            sp, lv = self.sampler.run_trial(feats[idx], i)
            m = summarize(sp, lv)
            probs[idx] = m.probs
            ent[idx], mi[idx], du[idx] = m.entropy, m.mutual_info, m.data_uncertainty
            pc[idx] = self._calibrate(m)
        self._started = False
        if np.isnan(ent).any():
            raise ValueError(f"{int(np.isnan(ent).sum())} frames belong to no trial")
        distance, familiar = self._gate(feats[:, : self.config.feature_dim])
        return SplitEvaluation(
            probs=probs,
            target=probs.argmax(axis=1),
            entropy=ent,
            mutual_info=mi,
            data_uncertainty=du,
            p_calibrated=pc,
            feature_distance=distance,
            in_distribution=familiar,
        )

    def evaluate_split(self, fs: FeatureSet, *, progress: bool = False) -> SplitEvaluation:
        if fs.extra_names != self.config.extra:
            raise UserError(
                f"features carry extra inputs {fs.extra_names}, run {self.run.dir} was "
                f"trained with {self.config.extra}"
            )
        return self.evaluate_trials(fs.feats, fs.trials, progress=progress)

    # ------------------------------------------------------------ helpers
    def _input(self, feats: np.ndarray, extra: np.ndarray | None) -> np.ndarray:
        f = np.asarray(feats, dtype=np.float32).reshape(-1)
        if f.shape[0] != self.config.feature_dim:
            raise UserError(
                f"got {f.shape[0]} features; run {self.run.dir} needs {self.config.feature_dim}"
            )
        if self.config.extra_dim:
            if extra is None:
                raise UserError(
                    f"run {self.run.dir} needs extra inputs {self.config.extra} "
                    f"({self.config.extra_dim} values)"
                )
            e = np.asarray(extra, dtype=np.float32).reshape(-1)
            if e.shape[0] != self.config.extra_dim:
                raise UserError(
                    f"got {e.shape[0]} extra values; run {self.run.dir} needs "
                    f"{self.config.extra_dim}"
                )
            f = np.concatenate([f, e])
        return f

    def _calibrate(self, m: Measures) -> np.ndarray:
        top: np.ndarray = m.probs.max(axis=-1)
        if self.config.head.bayesian and self.calibrator is not None:
            u = np.stack([m.entropy, m.mutual_info, m.data_uncertainty], axis=-1)
            return cap_at_head(self.calibrator(u), top)
        return top

    def _gate(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feature distance and in-distribution flag of (..., feature_dim) features."""
        if self.density is None:
            shape = np.shape(feats)[:-1]
            return np.full(shape, np.nan), np.ones(shape, dtype=bool)
        return self.density.gate(feats)


def _check_frame(rgb: np.ndarray) -> None:
    shape = getattr(rgb, "shape", None)
    if (
        not isinstance(rgb, np.ndarray)
        or rgb.ndim != 3
        or rgb.shape[2] != 3
        or rgb.dtype != np.uint8
    ):
        raise UserError(
            f"frames must be uint8 RGB of shape (H, W, 3); got shape {shape}, "
            f"dtype {getattr(rgb, 'dtype', None)}"
        )
    if min(rgb.shape[:2]) < MIN_FRAME_SIDE:
        raise UserError(
            f"frame of {rgb.shape[0]}×{rgb.shape[1]} pixels is too small; the backbone needs "
            f"at least {MIN_FRAME_SIDE}×{MIN_FRAME_SIDE} (it resizes to its input size)"
        )


def load_recognizer(
    run_dir: Path,
    *,
    backbone: FeatureExtractor | None = None,
    T: int = 100,
    seed: int = 0,
    load_backbone: bool = True,
    runtime: str = "auto",
) -> BayesianRecognizer:
    """A recognizer for a run folder. Without ``backbone`` the default
    ``models.backbone.extractor.Backbone`` at the run's input size is loaded on ``runtime``
    (unless ``load_backbone`` is False, for feature-only use)."""
    run = load_run(Path(run_dir))
    if backbone is None and load_backbone:
        from models.backbone.extractor import Backbone

        backbone = Backbone.load(input_size=run.config.input_size, runtime=runtime)
    if backbone is not None:
        if backbone.feature_dim != run.config.feature_dim:
            raise CheckpointError(
                f"{run.dir}: the head takes {run.config.feature_dim} backbone features, "
                f"this backbone gives {backbone.feature_dim}"
            )
        bid = getattr(backbone, "id", None)
        want = run.config.backbone_id
        if want is not None and bid is not None and bid != want:
            if getattr(backbone, "network_id", None) != want:
                raise CheckpointError(
                    f"{run.dir}: trained on features of backbone {want}, "
                    f"got backbone {bid}; pass the same backbone or retrain"
                )
            # The same network at another precision (int8): its features approximate the
            # ones the head and calibrator were fitted on (docs/backbone.md measures it).
            log.warning(
                "%s: trained on the fp32 features of backbone %s; running on its %s features",
                run.dir,
                want,
                getattr(backbone, "runtime", "other"),
            )
    return BayesianRecognizer(run, backbone=backbone, T=T, seed=seed)
