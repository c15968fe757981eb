"""The paper's evaluation on the simulator (Section IV): from per-frame results to the
``metrics`` dict and the figures. Pure: no training, no files read (figures are written).

:func:`compute_metrics` and :func:`make_figures` take per-frame arrays
(:class:`FrameResults` per test set and model, plus each set's label columns) and return
the ``metrics`` dict of ``docs/evaluation.md`` / write the PNGs. The pipeline that makes
those arrays (``grasp experiment``) is :mod:`models.experiment.pipeline`.

Test sets and frames (Section IV-B/C):

========  ==============================  ===========================================
set       data                            accuracy frames (Table I)
========  ==============================  ===========================================
Clean     SyTj ``clean``                  evident (segment E)
Noisy     SyTj ``noisy`` (80 % artifacts)  evident
UfBg      SyTj ``ufbg`` (held-out bg)     evident
UdTg      SyTj ``udtg`` (unknown objects)  — (no defined target: used for Figs. 5–6)
GrTj      human-like ``grtj_clean``        from the recognised gesture (t = 0,
                                          :mod:`models.metrics.gesture`) while the
                                          arm moves toward the target (not ``H``)
InSf      SyTj ``clean``, models trained  evident
          on ``insf_train``
========  ==============================  ===========================================

The GrTj frames Table I counted before t = 0 was the recognised gesture (every frame
not in ``H``) are kept beside it as "GrTj, all motion" (``grtj_gesture`` in the metrics),
and the accuracy by reach progress is computed over them.

ECE/MCE (Table II) use all frames of a set. The GrTj models are trained on the human-like
training split, as in the paper; the extra-sensing models add the arm velocity to the
GrTj image features.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.experiment.figures import (
    GROUP_ORDER,
    plot_cdf_grid,
    plot_reliability,
    plot_sr_npc,
    plot_trial_trace,
)
from models.experiment.report import (
    BAYESIAN_MODELS,
    MODELS,
    SCHEMA_VERSION,
    decision_summary,
    group_summary,
    ordered_block,
)
from models.metrics.classification import (
    DEFAULT_N_BINS,
    ReliabilityBins,
    accuracy,
    accuracy_by_progress,
    reliability_bins,
    trial_progress,
)
from models.metrics.decision import BinnedCurve, sweep_thresholds
from models.metrics.gesture import GestureRule, recognised_by_trial

__all__ = [
    "ACCURACY_SETS",
    "CALIBRATION_SETS",
    "DECISION_SETS",
    "LABEL_COLUMNS",
    "FrameResults",
    "accuracy_mask",
    "all_motion_mask",
    "compute_metrics",
    "frame_groups",
    "gesture_mask",
    "make_figures",
]

#: Test sets in table order, with the dataset split each reads.
SET_SPLITS: dict[str, str] = {
    "Clean": "clean",
    "Noisy": "noisy",
    "UfBg": "ufbg",
    "UdTg": "udtg",
    "GrTj": "grtj_clean",
    "InSf": "clean",
}
ACCURACY_SETS = ("Clean", "Noisy", "UfBg", "GrTj", "InSf")
CALIBRATION_SETS = ("Clean", "Noisy", "UfBg", "GrTj", "InSf")
DECISION_SETS = ("Clean", "Noisy", "UfBg", "GrTj")
UNCERTAINTY_MEASURES = ("entropy", "mutual_info", "data_uncertainty")
#: The label columns :func:`compute_metrics` and :func:`make_figures` read (GrTj's gesture
#: is recognised on ``speed`` over ``time``).
LABEL_COLUMNS = ("trial", "target", "evident", "segment", "distance", "artifact", "speed", "time")


@dataclass
class FrameResults:
    """One model on one test set, per frame (rows in the split's frame order).

    ``confidence`` is the headline confidence: the calibration network's probability for
    the Bayesian models, max softmax for the baselines. ``alternatives`` holds other
    confidences for the same predictions, by method name (``raw``, ``temperature``,
    ``isotonic``, ``calnet_entropy``, …).
    """

    pred: NDArray[np.int64]
    confidence: NDArray[np.float64]
    entropy: NDArray[np.float64]
    mutual_info: NDArray[np.float64]
    data_uncertainty: NDArray[np.float64]
    alternatives: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.pred = np.asarray(self.pred, dtype=np.int64)
        n = len(self.pred)
        for name in ("confidence", "entropy", "mutual_info", "data_uncertainty"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (n,):
                raise ValueError(f"FrameResults.{name} has shape {a.shape}; expected ({n},)")
            setattr(self, name, a)
        for k, v in list(self.alternatives.items()):
            a = np.asarray(v, dtype=np.float64)
            if a.shape != (n,):
                raise ValueError(
                    f"alternative confidence {k!r} has shape {a.shape}; expected ({n},)"
                )
            self.alternatives[k] = a

    def __len__(self) -> int:
        return len(self.pred)


def _col(labels: Mapping[str, Any], name: str, n: int) -> NDArray[Any]:
    if name not in labels:
        raise ValueError(f"labels lack the column {name!r}")
    a = np.asarray(labels[name])
    if a.shape != (n,):
        raise ValueError(f"label column {name!r} has shape {a.shape}; expected ({n},)")
    return a


def all_motion_mask(labels: Mapping[str, Any]) -> NDArray[np.bool_]:
    """GrTj frames while the arm moves toward the target, from the trial's first frame on:
    every segment except ``H`` (the arm halted in front of the object). Table I's GrTj
    frames before t = 0 was the recognised gesture ("GrTj, all motion")."""
    n = len(np.asarray(labels["target"]))
    return np.asarray(_col(labels, "segment", n) != "H", dtype=bool)


def gesture_mask(labels: Mapping[str, Any]) -> NDArray[np.bool_]:
    """Frames at or after the moment the reach-to-grasp gesture is recognised (t = 0), by
    the fixed causal speed rule of :mod:`models.metrics.gesture` on the ``speed`` and
    ``time`` labels, each trial on its own."""
    n = len(np.asarray(labels["target"]))
    return recognised_by_trial(
        _col(labels, "trial", n), _col(labels, "speed", n), _col(labels, "time", n)
    )


def accuracy_mask(set_name: str, labels: Mapping[str, Any]) -> NDArray[np.bool_]:
    """Frames Table I counts: evident frames (SyTj), or for GrTj the frames from the
    recognised gesture on (t = 0, :func:`gesture_mask`) while the arm moves toward the
    target (:func:`all_motion_mask`)."""
    n = len(np.asarray(labels["target"]))
    if set_name == "GrTj":
        return all_motion_mask(labels) & gesture_mask(labels)
    return np.asarray(_col(labels, "evident", n), dtype=bool)


def frame_groups(
    labels_by_set: Mapping[str, Mapping[str, Any]],
) -> dict[str, tuple[str, NDArray[np.bool_]]]:
    """The frame groups of Figs. 5–6: group → (test set, mask). Evident, Noisy, UfBg and
    UdTg are the evident frames of Clean, Noisy, UfBg and UdTg; Ambiguous the other
    frames of Clean. Groups whose set is missing are left out."""
    out: dict[str, tuple[str, NDArray[np.bool_]]] = {}
    source = {"Evident": "Clean", "Noisy": "Noisy", "UfBg": "UfBg", "UdTg": "UdTg"}
    for group, ds in source.items():
        if ds in labels_by_set:
            lab = labels_by_set[ds]
            out[group] = (ds, np.asarray(_col(lab, "evident", len(lab["target"])), dtype=bool))
    if "Clean" in labels_by_set:
        lab = labels_by_set["Clean"]
        ev = np.asarray(_col(lab, "evident", len(lab["target"])), dtype=bool)
        out["Ambiguous"] = ("Clean", ~ev)
    return {g: out[g] for g in GROUP_ORDER if g in out}


def _reliability(
    fr: FrameResults, target: NDArray[Any], conf: NDArray[np.float64], n_bins: int
) -> ReliabilityBins:
    return reliability_bins(np.clip(conf, 0.0, 1.0), fr.pred == target, n_bins)


def compute_metrics(
    results: Mapping[str, Mapping[str, FrameResults]],
    labels_by_set: Mapping[str, Mapping[str, Any]],
    class_orientation: Sequence[float],
    *,
    extra_sensing: Mapping[str, FrameResults] | None = None,
    run: Mapping[str, Any] | None = None,
    n_bins: int = DEFAULT_N_BINS,
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    """The ``metrics`` dict (schema in docs/evaluation.md) from per-frame results.

    ``results[set][model]``; ``labels_by_set[set]`` needs ``target`` (−1 = undefined),
    ``trial``, ``evident`` and, for GrTj, ``segment``, ``speed`` and ``time``.
    ``class_orientation[c]`` is the grasp angle of class ``c`` (the decision rule compares
    angles). ``extra_sensing[model]`` are the GrTj results of the models fed image features
    + arm velocity.
    """
    orient = np.asarray(class_orientation, dtype=np.float64)
    metrics: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "run": {**dict(run or {}), "n_bins": int(n_bins)},
        "notes": list(notes),
        "accuracy": {},
        "calibration": {},
        "posthoc": {},
        "decision": {},
        "confidence_by_group": {},
        "uncertainty_by_group": {},
        "uncertainty_by_artifact": {},
        "accuracy_by_progress": {},
    }
    for ds, per_model in results.items():
        if ds not in labels_by_set:
            raise ValueError(f"results for {ds!r} but no labels")
        lab = labels_by_set[ds]
        target = np.asarray(lab["target"], dtype=np.int64)
        for model, fr in per_model.items():
            if len(fr) != len(target):
                raise ValueError(f"{model} on {ds}: {len(fr)} frames, labels have {len(target)}")
            if ds in ACCURACY_SETS:
                acc = accuracy(fr.pred, target, accuracy_mask(ds, lab))
                metrics["accuracy"].setdefault(ds, {})[model] = acc
            if ds in CALIBRATION_SETS:
                rb = _reliability(fr, target, fr.confidence, n_bins)
                metrics["calibration"].setdefault(ds, {})[model] = {
                    "ece": rb.ece,
                    "mce": rb.mce,
                    "n": rb.total,
                    "reliability": rb.to_dict(),
                }
                for method, conf in fr.alternatives.items():
                    rb2 = _reliability(fr, target, conf, n_bins)
                    metrics["posthoc"].setdefault(method, {}).setdefault(ds, {})[model] = {
                        "ece": rb2.ece,
                        "mce": rb2.mce,
                    }
            if ds in DECISION_SETS:
                valid = target >= 0
                sw = sweep_thresholds(
                    np.asarray(lab["trial"])[valid],
                    orient[fr.pred[valid]],
                    np.clip(fr.confidence[valid], 0.0, 1.0),
                    orient[target[valid]],
                )
                metrics["decision"].setdefault(ds, {})[model] = decision_summary(sw)
    # Table order (Clean, Noisy, UfBg, UdTg, GrTj, InSf) and model order, whatever the
    # order the results came in.
    for key in ("accuracy", "calibration", "decision"):
        metrics[key] = ordered_block(metrics[key])
    metrics["posthoc"] = {k: ordered_block(v) for k, v in metrics["posthoc"].items()}
    groups = frame_groups({ds: labels_by_set[ds] for ds in results if ds in labels_by_set})
    models_seen = [m for m in MODELS if any(m in per for per in results.values())]
    for model in models_seen:
        conf_g: dict[str, Any] = {}
        unc_g: dict[str, dict[str, Any]] = {m: {} for m in UNCERTAINTY_MEASURES}
        for group, (ds, mask) in groups.items():
            got = results[ds].get(model)
            if got is None:
                continue
            conf_g[group] = group_summary(got.confidence[mask])
            for measure in UNCERTAINTY_MEASURES:
                unc_g[measure][group] = group_summary(getattr(got, measure)[mask])
        metrics["confidence_by_group"][model] = conf_g
        metrics["uncertainty_by_group"][model] = unc_g
    metrics["uncertainty_by_artifact"] = uncertainty_by_artifact(results, labels_by_set)
    if "GrTj" in results:
        metrics["accuracy_by_progress"]["GrTj"] = progress_block(
            results["GrTj"], labels_by_set["GrTj"]
        )
        metrics["grtj_gesture"] = gesture_block(results["GrTj"], labels_by_set["GrTj"])
    if extra_sensing:
        lab = labels_by_set["GrTj"]
        target = np.asarray(lab["target"], dtype=np.int64)
        mask = accuracy_mask("GrTj", lab)
        block: dict[str, Any] = {}
        for model, fr in extra_sensing.items():
            image = (results.get("GrTj") or {}).get(model)
            block[model] = {
                "image": accuracy(image.pred, target, mask) if image is not None else None,
                "image+velocity": accuracy(fr.pred, target, mask),
            }
        metrics["extra_sensing"] = {"GrTj": block}
    return metrics


#: Bins of trial progress for :func:`progress_block`.
PROGRESS_BINS = 10


def progress_label(k: int, n_bins: int = PROGRESS_BINS) -> str:
    """The key of progress bin ``k``: ``"0.0-0.1"`` … ``"0.9-1.0"``."""
    return f"{k / n_bins:.1f}-{(k + 1) / n_bins:.1f}"


def progress_rows(
    pred: NDArray[Any], target: NDArray[Any], progress: NDArray[Any], mask: NDArray[Any]
) -> dict[str, tuple[float, int]]:
    """``{bin: (accuracy, frames)}`` over the :data:`PROGRESS_BINS` bins of trial progress,
    bins without (selected) frames left out."""
    acc, counts = accuracy_by_progress(pred, target, progress, mask, PROGRESS_BINS)
    return {
        progress_label(k): (float(acc[k]), int(counts[k]))
        for k in range(PROGRESS_BINS)
        if counts[k] > 0
    }


def progress_block(
    per_model: Mapping[str, FrameResults], labels: Mapping[str, Any]
) -> dict[str, Any]:
    """Accuracy on the GrTj frames while the arm moves (all motion, from the trial's first
    frame) by trial progress: ``{"frames": {bin: n}, "frames_from_gesture": {bin: n},
    "accuracy": {model: {bin: acc}}}``; ``frames_from_gesture`` counts the frames of each
    bin that Table I counts (from t = 0). Bins without frames are left out."""
    target = np.asarray(labels["target"], dtype=np.int64)
    mask = all_motion_mask(labels) & (target >= 0)
    progress = trial_progress(np.asarray(labels["trial"]))
    rows = {
        m: progress_rows(per_model[m].pred, target, progress, mask)
        for m in MODELS
        if m in per_model
    }
    frames = {b: n for b, (_, n) in next(iter(rows.values()), {}).items()}
    _, from_gesture = accuracy_by_progress(
        target, target, progress, mask & gesture_mask(labels), PROGRESS_BINS
    )
    return {
        "frames": frames,
        "frames_from_gesture": {
            progress_label(k): int(from_gesture[k])
            for k in range(PROGRESS_BINS)
            if progress_label(k) in frames
        },
        "accuracy": {m: {b: a for b, (a, _) in r.items()} for m, r in rows.items()},
    }


def gesture_block(
    per_model: Mapping[str, FrameResults], labels: Mapping[str, Any]
) -> dict[str, Any]:
    """Table I's GrTj frames from the recognised gesture beside the earlier all-motion
    frames: the rule, how many trials it recognised and when (seconds after the trial's
    first frame), the frame counts and each model's accuracy on all-motion frames."""
    target = np.asarray(labels["target"], dtype=np.int64)
    defined = target >= 0
    motion = all_motion_mask(labels) & defined
    recognised = gesture_mask(labels)
    trial = np.asarray(labels["trial"])
    time = np.asarray(labels["time"], dtype=np.float64)
    onsets = []
    trials = np.unique(trial)
    for k in trials:
        rows = np.flatnonzero(trial == k)
        hit = rows[recognised[rows]]
        if hit.size:
            onsets.append(float(time[hit[0]] - time[rows[0]]))
    return {
        "rule": GestureRule().to_dict(),
        "trials": len(trials),
        "trials_recognised": len(onsets),
        "onset_s": {
            "median": float(np.median(onsets)) if onsets else None,
            "max": float(np.max(onsets)) if onsets else None,
        },
        "frames": {
            "from_gesture": int((motion & recognised).sum()),
            "all_motion": int(motion.sum()),
        },
        "accuracy_all_motion": {
            m: accuracy(per_model[m].pred, target, motion) for m in MODELS if m in per_model
        },
    }


#: The Noisy set's artifact kinds, in report order (``none``: a clean frame of that set).
ARTIFACT_ORDER = ("none", "occlusion", "blur", "illumination", "irrelevant")


def uncertainty_by_artifact(
    results: Mapping[str, Mapping[str, FrameResults]],
    labels_by_set: Mapping[str, Mapping[str, Any]],
) -> dict[str, dict[str, dict[str, Any]]]:
    """Mean uncertainties per artifact kind: ``{model: {row: {measure: mean, "n": n}}}``.

    Rows: ``Clean evident`` (the evident frames of Clean, no artifact), then the evident
    frames of the Noisy set by artifact kind (``none`` included): like-for-like, since
    non-evident frames carry a high uncertainty of their own whatever the artifact. Needs
    the ``artifact`` label column; empty without it.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    noisy_lab = labels_by_set.get("Noisy")
    if noisy_lab is None or "artifact" not in noisy_lab or "Noisy" not in results:
        return out
    art = np.asarray(noisy_lab["artifact"]).astype(str)
    noisy_ev = np.asarray(noisy_lab["evident"], dtype=bool)
    clean_lab = labels_by_set.get("Clean")
    for model, fr in results["Noisy"].items():
        rows: dict[str, dict[str, Any]] = {}
        clean = (results.get("Clean") or {}).get(model)
        if clean is not None and clean_lab is not None:
            ev = np.asarray(clean_lab["evident"], dtype=bool)
            rows["Clean evident"] = _measure_means(clean, ev)
        for kind in ARTIFACT_ORDER:
            mask = (art == kind) & noisy_ev
            if mask.any():
                rows[f"Noisy evident, {kind}"] = _measure_means(fr, mask)
        out[model] = rows
    return {m: out[m] for m in MODELS if m in out}


def _measure_means(fr: FrameResults, mask: NDArray[np.bool_]) -> dict[str, Any]:
    row: dict[str, Any] = {"n": int(mask.sum())}
    for measure in UNCERTAINTY_MEASURES:
        row[measure] = float(np.mean(getattr(fr, measure)[mask]))
    return row


def make_figures(
    out_dir: Path,
    results: Mapping[str, Mapping[str, FrameResults]],
    labels_by_set: Mapping[str, Mapping[str, Any]],
    metrics: Mapping[str, Any],
    *,
    trace_trial: int | None = None,
) -> dict[str, Path]:
    """Write the figures that the available results allow; return name → PNG path."""
    out_dir = Path(out_dir)
    figs: dict[str, Path] = {}
    # Fig. 4: one Clean trial, BMLP trained on all data and on the insufficient set.
    if "Clean" in labels_by_set:
        lab = labels_by_set["Clean"]
        trial = np.asarray(lab["trial"])
        chosen = int(trial[0]) if trace_trial is None else int(trace_trial)
        rows = np.flatnonzero(trial == chosen)
        for tag, ds in (("full", "Clean"), ("insf", "InSf")):
            fr = (results.get(ds) or {}).get("BMLP")
            if fr is None or rows.size == 0:
                continue
            target = np.asarray(lab["target"])[rows]
            figs[f"fig4_{tag}"] = plot_trial_trace(
                out_dir / f"fig4_{tag}.png",
                entropy=fr.entropy[rows],
                mutual_info=fr.mutual_info[rows],
                data_uncertainty=fr.data_uncertainty[rows],
                p_calibrated=fr.confidence[rows],
                correct=fr.pred[rows] == target,
                distance=np.asarray(lab["distance"], dtype=float)[rows],
                segments=[str(s) for s in np.asarray(lab["segment"])[rows]],
                title=f"BMLP ({'insufficient' if tag == 'insf' else 'full'} training), "
                f"Clean trial {chosen}",
            )
    # Figs. 5–6: CDFs per frame group.
    groups = frame_groups({ds: labels_by_set[ds] for ds in results if ds in labels_by_set})
    conf_data: dict[str, dict[str, Any]] = {"calibrated probability": {}}
    unc_data: dict[str, dict[str, Any]] = {m: {} for m in UNCERTAINTY_MEASURES}
    for model in BAYESIAN_MODELS:
        cg: dict[str, Any] = {}
        ug: dict[str, dict[str, Any]] = {m: {} for m in UNCERTAINTY_MEASURES}
        for group, (ds, mask) in groups.items():
            fr = (results.get(ds) or {}).get(model)
            if fr is None:
                continue
            cg[group] = fr.confidence[mask]
            for m in UNCERTAINTY_MEASURES:
                ug[m][group] = getattr(fr, m)[mask]
        if cg:
            conf_data["calibrated probability"][model] = cg
            for m in UNCERTAINTY_MEASURES:
                unc_data[m][model] = ug[m]
    if conf_data["calibrated probability"]:
        figs["fig5"] = plot_cdf_grid(out_dir / "fig5.png", conf_data)
        figs["fig6"] = plot_cdf_grid(out_dir / "fig6.png", unc_data)
    # Fig. 7: reliability diagrams on Clean, calibrated Bayesian vs softmax baselines.
    cal = (metrics.get("calibration") or {}).get("Clean") or {}
    labels7 = {
        "BMLP": "BMLP calibrated",
        "MLP": "MLP softmax",
        "BGRU": "BGRU calibrated",
        "GRU": "GRU softmax",
    }
    panels = {
        labels7[m]: ReliabilityBins.from_dict(cal[m]["reliability"]) for m in MODELS if m in cal
    }
    if panels:
        figs["fig7"] = plot_reliability(out_dir / "fig7.png", panels, title="Clean test set")
    # Fig. 8: SR vs NPC.
    dec = metrics.get("decision") or {}
    curves = {
        ds: {m: BinnedCurve.from_dict(d["binned"]) for m, d in per.items()}
        for ds, per in dec.items()
    }
    if curves:
        figs["fig8"] = plot_sr_npc(out_dir / "fig8.png", curves)
    return figs
