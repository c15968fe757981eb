"""Adapting a trained run to a new camera and scene from labelled recordings.

``grasp adapt`` reads a dataset of ``grasp dataset from-recordings`` (one split per
recording), keeps whole recordings apart and:

1. splits the recordings into **fitting** and **evaluation** recordings (never a frame of
   one recording on both sides);
2. splits the reaches of the fitting recordings into those the head is fine-tuned on and
   the **held-out** ones (early stopping and the calibrator);
3. fine-tunes the head on the backbone features of its frames (the backbone is frozen:
   only the cached features are used), starting from the run's weights, with the
   training losses of ``models.training.train`` (eq. 6 for the Bayesian heads);
4. refits the calibration network on the held-out reaches, scored the way the
   recognizer runs (T MC-dropout samples);
5. fits the feature-density gate on the features of the frames it was fine-tuned on,
   with ``grasp density``'s fit (:func:`models.training.density_fit.fit_gate`: the
   class-conditional Gaussian, its threshold placed so that ``gate_keep`` of the evident
   held-out frames the adapted head gets right pass), so the console's autonomy gate is
   on for the adapted run as for the shipped ones;
6. measures the run before and after on the evaluation recordings: accuracy, ECE of p̂
   and the confident-error rate (wrong with p̂ ≥ θ, θ = 0.5 and 0.8), on p̂ alone and
   with the run's gate (``*_gated``: only the frames within the gate act).

The result is a run folder like ``grasp train`` + ``grasp calibrate`` + ``grasp density``
write, plus its model card (``MODEL_CARD.md``).
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from core.errors import UserError
from models.inference.checkpoint import Run, RunConfig
from models.inference.density import FeatureDensity
from models.inference.feature_set import FeatureSet
from models.inference.heads import Head
from models.inference.mc import torch_threads
from models.inference.recognizer import BayesianRecognizer
from models.metrics.classification import calibration_errors
from models.metrics.reliability import acting_rate, confident_error_rate, error_auroc
from models.training.density_fit import fit_gate
from models.training.losses import aleatoric_loss, l2_penalty
from models.training.train import score, train_epoch

log = logging.getLogger(__name__)

#: θ values of the confident-error rate in the model card (0.5 is the console's default).
THETAS: tuple[float, ...] = (0.5, 0.8)


@dataclass(frozen=True)
class AdaptConfig:
    epochs: int = 30
    patience: int = 5
    lr: float = 1e-3
    batch_size: int = 64
    l2: float = 1e-5
    n_draws: int = 10
    heldout_fraction: float = 0.3  # reaches of the fitting recordings kept out of training
    eval_fraction: float = 0.5  # recordings kept for evaluation when none are named
    eval_recordings: tuple[str, ...] = ()
    fit_recordings: tuple[str, ...] = ()  # only these recordings are fitted on (default: the rest)
    calibrator_epochs: int = 200
    #: share of the evident held-out frames the adapted head gets right that the density
    #: gate lets through (``grasp density --keep``)
    gate_keep: float = 0.95
    #: standardise the head's inputs with the new frames' mean and std (the camera's
    #: features sit elsewhere) before fine-tuning, instead of the original training set's
    restandardize: bool = False
    T: int | None = None  # MC samples (default: the run's)
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self) -> None:
        if not 0 < self.heldout_fraction < 1:
            raise UserError(f"--heldout must lie in (0, 1); got {self.heldout_fraction}")
        if not 0 < self.eval_fraction < 1:
            raise UserError(f"--eval-fraction must lie in (0, 1); got {self.eval_fraction}")
        if self.lr <= 0 or self.epochs < 1 or self.patience < 1:
            raise UserError("--lr must be positive, --epochs and --patience at least 1")
        if not 0 < self.gate_keep <= 1:
            raise UserError(f"--gate-keep must lie in (0, 1]; got {self.gate_keep}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["eval_recordings"] = list(self.eval_recordings)
        d["fit_recordings"] = list(self.fit_recordings)
        return d


@dataclass
class AdaptResult:
    run_dir: Path
    config: RunConfig
    head: Head
    calibrator: Any
    calibration: dict[str, Any]
    before: dict[str, Any]
    after: dict[str, Any]
    fit_recordings: list[str]
    eval_recordings: list[str]
    frames: dict[str, int]
    best_epoch: int
    T: int
    history: list[dict[str, float]] = field(default_factory=list)
    #: the adapted run's feature-density gate (None: none could be placed, see ``gate``)
    density: FeatureDensity | None = None
    #: how it was fitted and what it blocks (``grasp density``'s report, plus the
    #: held-out frames it blocks), or ``{"error": why}`` without a gate
    gate: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- splits


def _check_recordings(flag: str, wanted: Sequence[str], names: Sequence[str]) -> None:
    """Every recording ``flag`` names is one of the dataset's ``names``."""
    unknown = [n for n in wanted if n not in names]
    if unknown:
        raise UserError(
            f"{flag} names {', '.join(unknown)}, not a recording of the dataset "
            f"({', '.join(names)})"
        )


def split_recordings(names: Sequence[str], cfg: AdaptConfig) -> tuple[list[str], list[str]]:
    """(fitting, evaluation) recordings: the named ones for evaluation, or a seeded
    ``eval_fraction`` of them (at least one on each side); the others are fitted on (only
    those in ``fit_recordings`` when it names some)."""
    names = list(names)
    if len(names) < 2:
        raise UserError(
            f"adaptation needs at least two recordings (one to fit, one to evaluate on); "
            f"the dataset holds {len(names)}"
        )
    if cfg.eval_recordings:
        _check_recordings("--eval", cfg.eval_recordings, names)
        ev = [n for n in names if n in cfg.eval_recordings]
    else:
        k = min(len(names) - 1, max(1, round(cfg.eval_fraction * len(names))))
        rng = np.random.default_rng(cfg.seed)
        picked = set(rng.choice(len(names), size=k, replace=False).tolist())
        ev = [n for i, n in enumerate(names) if i in picked]
    fit = [n for n in names if n not in ev]
    if cfg.fit_recordings:
        _check_recordings("--fit", cfg.fit_recordings, names)
        both = [n for n in cfg.fit_recordings if n in ev]
        if both:
            raise UserError(f"{', '.join(both)} cannot be fitted on and evaluated on at once")
        fit = [n for n in fit if n in cfg.fit_recordings]
    if not fit:
        raise UserError("every recording is kept for evaluation; leave one to fit on")
    return fit, ev


def concat(sets: Sequence[FeatureSet]) -> FeatureSet:
    """One feature set of several (trials renumbered, class names of the first)."""
    if not sets:
        raise ValueError("nothing to concatenate")
    offset = 0
    trials: list[np.ndarray] = []
    for fs in sets:
        trials.extend(t + offset for t in fs.trials)
        offset += len(fs)
    ev = [fs.evident for fs in sets]
    return FeatureSet(
        feats=np.concatenate([np.asarray(fs.feats) for fs in sets]),
        targets=np.concatenate([fs.targets for fs in sets]),
        trials=trials,
        evident=None if any(e is None for e in ev) else np.concatenate(ev),  # type: ignore[arg-type]
        class_names=sets[0].class_names,
        extra_names=sets[0].extra_names,
        extra_dim=sets[0].extra_dim,
    )


def subset(fs: FeatureSet, trial_ids: Sequence[int]) -> FeatureSet:
    """The frames of some trials of ``fs``, trials in the given order."""
    rows = [fs.trials[i] for i in trial_ids]
    idx = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    trials, start = [], 0
    for r in rows:
        trials.append(np.arange(start, start + len(r)))
        start += len(r)
    return FeatureSet(
        feats=np.asarray(fs.feats)[idx],
        targets=fs.targets[idx],
        trials=trials,
        evident=None if fs.evident is None else fs.evident[idx],
        class_names=fs.class_names,
        extra_names=fs.extra_names,
        extra_dim=fs.extra_dim,
    )


def split_reaches(
    sets: Sequence[FeatureSet], fraction: float, seed: int
) -> tuple[FeatureSet, FeatureSet]:
    """(train, held-out) of the fitting recordings: a seeded ``fraction`` of each
    recording's reaches is held out (at least one reach, when it has two)."""
    rng = np.random.default_rng(seed)
    train, held = [], []
    for fs in sets:
        n = len(fs.trials)
        if n == 0:
            continue
        k = 0 if n < 2 else min(n - 1, max(1, round(fraction * n)))
        out = set(rng.choice(n, size=k, replace=False).tolist()) if k else set()
        train.append(subset(fs, [i for i in range(n) if i not in out]))
        if out:
            held.append(subset(fs, sorted(out)))
    if not held:
        raise UserError(
            "the fitting recordings hold one reach each: nothing is left to stop early on and "
            "to calibrate with; record more reaches"
        )
    return concat(train), concat(held)


# ---------------------------------------------------------------------------- fine-tune


def _loss(head: Head, logits: torch.Tensor, logvar: Any, y: torch.Tensor, cfg: AdaptConfig) -> Any:
    if head.spec.bayesian and logvar is not None:
        data = aleatoric_loss(logits, logvar, y, n_draws=cfg.n_draws)
    else:
        data = nn.functional.cross_entropy(logits, y)
    return data + l2_penalty(head, cfg.l2)


def fine_tune(
    head: Head, train: FeatureSet, held: FeatureSet, cfg: AdaptConfig, *, progress: bool = True
) -> tuple[Head, int, list[dict[str, float]]]:
    """A copy of ``head`` fine-tuned on ``train`` (inputs standardised with ``train``'s
    statistics when ``cfg.restandardize``), with early stopping on the held-out
    cross-entropy; epoch 0 (before any step) counts, so the result is never worse on the
    held-out reaches than where the fine-tuning started."""
    with torch_threads(cfg.threads):
        head = copy.deepcopy(head)
        if cfg.restandardize:
            feats = np.asarray(train.feats, dtype=np.float32)
            head.set_input_stats(
                torch.from_numpy(np.ascontiguousarray(feats.mean(axis=0))),
                torch.from_numpy(np.ascontiguousarray(feats.std(axis=0, ddof=1))),
            )
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng(cfg.seed)
        opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
        start = score(head, held)
        history = [{"epoch": 0.0, **{f"val_{k}": v for k, v in start.items()}}]
        best_ce, best_epoch, bad = start["ce"], 0, 0
        best_state = {k: v.clone() for k, v in head.state_dict().items()}
        bar = tqdm(range(1, cfg.epochs + 1), desc="adapt", unit="epoch", disable=not progress)
        for epoch in bar:
            train_loss = train_epoch(
                head,
                train,
                opt,
                rng,
                batch_size=cfg.batch_size,
                loss=lambda logits, logvar, y: _loss(head, logits, logvar, y, cfg),
            )
            v = score(head, held)
            history.append(
                {
                    "epoch": float(epoch),
                    "train_loss": train_loss,
                    **{f"val_{k}": val for k, val in v.items()},
                }
            )
            bar.set_postfix(loss=f"{train_loss:.3f}", val_acc=f"{v['accuracy']:.3f}")
            if v["ce"] < best_ce - 1e-5:
                best_ce, best_epoch, bad = v["ce"], epoch, 0
                best_state = {k: t.clone() for k, t in head.state_dict().items()}
            else:
                bad += 1
                if bad >= cfg.patience:
                    break
        head.load_state_dict(best_state)
        head.eval()
    if not math.isfinite(best_ce):
        raise RuntimeError("fine-tuning diverged (held-out loss is not finite)")
    return head, best_epoch, history


# ----------------------------------------------------------------------------- measure


def reliability(run: Run, fs: FeatureSet, *, T: int, seed: int, progress: bool) -> dict[str, Any]:
    """Accuracy, ECE/MCE of p̂, confident-error and acting rates, error AUROC of ``run``
    over ``fs`` (T MC-dropout samples, the run's calibrator)."""
    rec = BayesianRecognizer(run, T=T, seed=seed, warn_uncalibrated=False)
    ev = rec.evaluate_split(fs, progress=progress)
    correct = ev.target == fs.targets
    p = ev.p_calibrated if run.config.head.bayesian else ev.confidence
    ece, mce = calibration_errors(p, correct)
    out: dict[str, Any] = {
        "frames": len(fs),
        "reaches": len(fs.trials),
        "accuracy": float(correct.mean()),
        "ece": float(ece),
        "mce": float(mce),
        "mean_p": float(np.mean(p)),
        "error_auroc": error_auroc(correct, p),
    }
    if fs.evident is not None and fs.evident.any():
        out["accuracy_late"] = float(correct[fs.evident].mean())
    for theta in THETAS:
        out[f"confident_error_rate@{theta:g}"] = confident_error_rate(correct, p, theta)
        out[f"acting_rate@{theta:g}"] = acting_rate(correct, p, theta)
    if run.density is not None and ev.in_distribution is not None and len(fs):
        # autonomy acts only within the gate: the rates of the frames on which it would act
        passes = np.asarray(ev.in_distribution, dtype=bool)
        out["gated"] = float(1.0 - passes.mean())
        for theta in THETAS:
            acts = (p >= theta) & passes
            out[f"confident_error_rate_gated@{theta:g}"] = float(np.mean(~correct & acts))
            out[f"acting_rate_gated@{theta:g}"] = float(np.mean(correct & acts))
    return out


def adapted_gate(
    train: FeatureSet,
    held: FeatureSet,
    predicted: np.ndarray,
    num_classes: int,
    *,
    keep: float,
) -> tuple[FeatureDensity | None, dict[str, Any]]:
    """The density gate of an adapted run: :func:`fit_gate` (``grasp density``'s fit) on
    the features of the frames the head was fine-tuned on, its threshold placed on the
    held-out reaches (``predicted``: the adapted head's class for each frame of ``held``),
    the stand-in for ``grasp density``'s validation split. Returns the density
    and a report of it (``grasp density``'s, plus the held-out frames it blocks); no
    density, and ``{"error": why}``, when no evident held-out frame is recognised
    correctly."""
    evident = np.ones(len(held), bool) if held.evident is None else np.asarray(held.evident)
    right = np.asarray(predicted) == held.targets
    try:
        dens, report = fit_gate(
            np.asarray(train.feats),
            train.targets,
            num_classes,
            np.asarray(held.feats),
            right,
            evident,
            keep=keep,
        )
    except UserError as e:
        log.warning("no density gate for the adapted run: %s", e)
        return None, {"error": str(e)}
    _, passes = dens.gate(np.asarray(held.feats))
    gate = {
        **report.to_dict(),
        "train_split": "the frames fine-tuned on",
        "every": 1,
        "norm_share": 0.0,
        "val_split": "held-out reaches",
        "shrinkage": dens.info.get("shrinkage"),
        "heldout_frames": len(held),
        "heldout_blocked": int((~passes).sum()),
    }
    return dens, gate


def adapt(
    run: Run,
    recordings: dict[str, FeatureSet],
    cfg: AdaptConfig,
    *,
    out_dir: Path,
    progress: bool = True,
) -> AdaptResult:
    """Fine-tune ``run``'s head on ``recordings`` (name → features of one recording) and
    refit its calibrator; measured before and after on the evaluation recordings."""
    from models.inference.calibration import fit_calibrator

    if run.config.extra:
        raise UserError(
            f"run {run.dir} takes extra inputs {list(run.config.extra)}, which recordings do "
            "not hold; adapt a run trained on image features alone"
        )
    if not run.config.head.bayesian:
        raise UserError(
            f"run {run.dir} is a {run.config.kind} baseline without a calibrator; adapt a "
            "bmlp or bgru run"
        )
    empty = [n for n, fs in recordings.items() if len(fs) == 0]
    for n in empty:
        log.warning("recording %s has no labelled frames; it is not used", n)
    names = [n for n in recordings if n not in empty]
    fit, ev = split_recordings(names, cfg)
    T = cfg.T or run.config.T
    eval_fs = concat([recordings[n] for n in ev])
    train, held = split_reaches([recordings[n] for n in fit], cfg.heldout_fraction, cfg.seed)
    log.info(
        "adapting on %d frames (%d reaches) of %s; %d held-out frames; evaluating on %d "
        "frames of %s",
        len(train),
        len(train.trials),
        ", ".join(fit),
        len(held),
        len(eval_fs),
        ", ".join(ev),
    )
    before = reliability(run, eval_fs, T=T, seed=cfg.seed, progress=progress)
    head, best_epoch, history = fine_tune(run.head, train, held, cfg, progress=progress)
    tuned = Run(dir=out_dir, config=run.config, head=head)
    rec = BayesianRecognizer(tuned, T=T, seed=cfg.seed, warn_uncalibrated=False)
    hv = rec.evaluate_split(held, progress=progress)
    correct = hv.target == held.targets
    cal, report = fit_calibrator(
        hv.uncertainties(),
        correct,
        raw_confidence=hv.confidence,
        epochs=cfg.calibrator_epochs,
        seed=cfg.seed,
        progress=progress,
    )
    density, gate = adapted_gate(
        train, held, hv.target, run.config.head.num_classes, keep=cfg.gate_keep
    )
    adapted = Run(dir=out_dir, config=run.config, head=head, calibrator=cal, density=density)
    after = reliability(adapted, eval_fs, T=T, seed=cfg.seed, progress=progress)
    config = RunConfig(
        head=run.config.head,
        class_names=run.config.class_names,
        feature_dim=run.config.feature_dim,
        backbone_id=run.config.backbone_id,
        input_size=run.config.input_size,
        extra=run.config.extra,
        extra_dim=run.config.extra_dim,
        T=run.config.T,
        seed=cfg.seed,
        train={
            "adapted_from": str(run.dir),
            "adapt": cfg.to_dict(),
            "fit_recordings": fit,
            "eval_recordings": ev,
            "base_train": run.config.train,
        },
    )
    return AdaptResult(
        run_dir=out_dir,
        config=config,
        head=head,
        calibrator=cal,
        calibration={**report.to_dict(), "split": "held-out reaches", "T": T},
        before=before,
        after=after,
        fit_recordings=fit,
        eval_recordings=ev,
        frames={"train": len(train), "heldout": len(held), "eval": len(eval_fs)},
        best_epoch=best_epoch,
        T=T,
        history=history,
        density=density,
        gate=gate,
    )


# -------------------------------------------------------------------------- model card


def _f(x: Any, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{100 * x:.1f} %" if pct else f"{x:.3f}"


def _gate_text(r: AdaptResult) -> str:
    g = r.gate
    if r.density is None:
        return (
            f"None: {g.get('error', 'not fitted')}. Autonomy is not gated on this run's features."
        )
    held, blocked = int(g["heldout_frames"]), int(g["heldout_blocked"])
    return (
        f"`density.npz`: the class-conditional Gaussian of `grasp density` (one shrunk "
        f"covariance, shrinkage {_f(g.get('shrinkage'))}) on the backbone features of the "
        f"{g['train_frames']} frames fine-tuned on. Threshold: feature distance ≤ "
        f"{g['threshold']:.3f}, the smallest that lets {100 * g['keep']:.0f} % of the "
        f"{g['val_frames']} evident held-out frames the adapted head gets right through "
        f"(it lets {_f(g['val_pass_evident_right'], True)} through). It blocks {blocked} of "
        f"the {held} held-out frames ({_f(blocked / held if held else None, True)}) and "
        f"{_f(r.after.get('gated'), True)} of the evaluation frames. Autonomy does not act "
        "on a frame beyond it (the console shows: density gate)."
    )


def model_card(r: AdaptResult, *, base: Path, data: Path, command: str) -> str:
    """MODEL_CARD.md of an adapted run."""
    b, a = r.before, r.after
    rows = [
        ("accuracy (every labelled frame)", "accuracy", True),
        ("accuracy (second half of each reach)", "accuracy_late", True),
        ("ECE of p̂ (10 bins)", "ece", False),
        ("MCE of p̂", "mce", False),
        ("confident errors: wrong with p̂ ≥ 0.5", "confident_error_rate@0.5", True),
        ("confident errors: wrong with p̂ ≥ 0.8", "confident_error_rate@0.8", True),
        ("acting rate: right with p̂ ≥ 0.5", "acting_rate@0.5", True),
        ("AUROC of p̂ for errors", "error_auroc", False),
        ("held back by the density gate", "gated", True),
        (
            "with the gate: wrong with p̂ ≥ 0.5, within the gate",
            "confident_error_rate_gated@0.5",
            True,
        ),
        (
            "with the gate: wrong with p̂ ≥ 0.8, within the gate",
            "confident_error_rate_gated@0.8",
            True,
        ),
        ("with the gate: right with p̂ ≥ 0.5, within the gate", "acting_rate_gated@0.5", True),
    ]
    table = "\n".join(
        f"| {label} | {_f(b.get(k), pct)} | {_f(a.get(k), pct)} |" for label, k, pct in rows
    )
    cal = r.calibration
    return f"""# Model card: {r.config.kind} adapted from recordings

Adapted from `{base}` with `grasp adapt` on the recordings of `{data}`: the head
fine-tuned on backbone features of their frames (backbone `{r.config.backbone_id}` at
{r.config.input_size} px, frozen), the calibration network refitted on held-out reaches.
Classes: {", ".join(r.config.class_names)}.

Command: `{command}`

## Data
- Fitted on: {", ".join(r.fit_recordings)}: {r.frames["train"]} frames trained on,
  {r.frames["heldout"]} frames of held-out reaches (early stopping and the calibrator).
- Evaluated on recordings it never saw: {", ".join(r.eval_recordings)}
  ({b["frames"]} frames, {b["reaches"]} reaches).
- Labels come from the recordings (`grasp dataset from-recordings`: reach targets, study
  actions or grasp moments); see the dataset's `manifest.json` for the counts.

## Before and after, on the evaluation recordings
T = {r.T} MC-dropout samples, seed {r.config.seed}. *Before*: `{base}` with its own
calibrator and density gate (where it has one); *after*: this run. Confident errors and
acting are shares of all the evaluation frames; *with the gate* counts only the frames
within the run's feature-density gate, the frames on which the wrist may turn by itself.

| measure | before | after |
|---|---:|---:|
{table}

## Training
Best epoch {r.best_epoch} of {len(r.history) - 1} (epoch 0 = the run as it was); calibrator
fitted on {cal["n_frames"]} held-out frames (accuracy {_f(cal["accuracy"])}, ECE of max p*
{_f(cal["ece_raw"])} → {_f(cal["ece_calibrated"])} after calibration).

## Density gate
{_gate_text(r)}

## Limits
It is adapted to the camera and scene of these recordings: measure it again before using
it anywhere else. The recordings' labels are only as good as their source (a grasp-moment
label names the class whose grasp angle the user turned the wrist to).
"""
