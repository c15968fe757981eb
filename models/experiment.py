"""The paper's evaluation on the simulator (Section IV): from per-frame results to
metrics.json, figures and report.html.

Two layers:

* :func:`compute_metrics` and :func:`make_figures` are pure: they take per-frame arrays
  (:class:`FrameResults` per test set and model, plus each set's label columns) and
  return the ``metrics`` dict of ``docs/evaluation.md`` / write the PNGs.
* :func:`run_experiment` is the pipeline behind ``grasp experiment``: dataset → backbone
  features → train BMLP, BGRU, MLP, GRU → calibrate → evaluate on every test set →
  metrics, figures, report. Every stage caches its output under the run folder, so a
  re-run resumes from what is there.

Test sets and frames (Section IV-B/C):

========  ==============================  ===========================================
set       data                            accuracy frames (Table I)
========  ==============================  ===========================================
Clean     SyTj ``clean``                  evident (segment E)
Noisy     SyTj ``noisy`` (80 % artifacts)  evident
UfBg      SyTj ``ufbg`` (held-out bg)     evident
UdTg      SyTj ``udtg`` (unknown objects)  — (no defined target: used for Figs. 5–6)
GrTj      human-like ``grtj_clean``        arm moving toward the target (not ``H``)
InSf      SyTj ``clean``, models trained  evident
          on ``insf_train``
========  ==============================  ===========================================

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

from models.decision import BinnedCurve, sweep_thresholds
from models.figures import (
    GROUP_ORDER,
    plot_cdf_grid,
    plot_reliability,
    plot_sr_npc,
    plot_trial_trace,
)
from models.metrics import DEFAULT_N_BINS, ReliabilityBins, accuracy, reliability_bins
from models.report import BAYESIAN_MODELS, MODELS, SCHEMA_VERSION, decision_summary, group_summary

__all__ = [
    "ACCURACY_SETS",
    "CALIBRATION_SETS",
    "DECISION_SETS",
    "FrameResults",
    "accuracy_mask",
    "compute_metrics",
    "frame_groups",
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


def accuracy_mask(set_name: str, labels: Mapping[str, Any]) -> NDArray[np.bool_]:
    """Frames Table I counts: evident frames (SyTj), or frames while the arm moves toward
    the target (GrTj: every segment except ``H``, the arm halted in front of the object)."""
    n = len(np.asarray(labels["target"]))
    if set_name == "GrTj":
        return np.asarray(_col(labels, "segment", n) != "H", dtype=bool)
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


def _ordered(block: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """``block[set][model]`` re-keyed in the canonical set and model order."""
    sets = [ds for ds in SET_SPLITS if ds in block] + [ds for ds in block if ds not in SET_SPLITS]
    out: dict[str, dict[str, Any]] = {}
    for ds in sets:
        per = block[ds]
        models = [m for m in MODELS if m in per] + [m for m in per if m not in MODELS]
        out[ds] = {m: per[m] for m in models}
    return out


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
    ``trial``, ``evident`` and, for GrTj, ``segment``. ``class_orientation[c]`` is the grasp
    angle of class ``c`` (the decision rule compares angles). ``extra_sensing[model]`` are
    the GrTj results of the models fed image features + arm velocity.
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
        metrics[key] = _ordered(metrics[key])
    metrics["posthoc"] = {k: _ordered(v) for k, v in metrics["posthoc"].items()}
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


# =========================================================================== pipeline


@dataclass(frozen=True)
class ExperimentPreset:
    """Sizes of one ``grasp experiment`` run. ``dataset`` names a ``sim.presets`` preset."""

    name: str
    dataset: str
    epochs: int
    patience: int
    T: int  # Monte-Carlo samples at evaluation
    calib_epochs: int
    calib_patience: int
    backbone_runtime: str = "auto"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "dataset": self.dataset,
            "epochs": self.epochs,
            "patience": self.patience,
            "T": self.T,
            "calib_epochs": self.calib_epochs,
            "calib_patience": self.calib_patience,
            "backbone_runtime": self.backbone_runtime,
        }


EXPERIMENT_PRESETS: dict[str, ExperimentPreset] = {
    # Smoke run: every stage on a few trials of 32-pixel frames, numbers meaningless.
    "tiny": ExperimentPreset(
        "tiny",
        "tiny",
        epochs=3,
        patience=2,
        T=8,
        calib_epochs=15,
        calib_patience=5,
        backbone_runtime="torch",
    ),
    "quick": ExperimentPreset(
        "quick", "quick", epochs=40, patience=6, T=30, calib_epochs=150, calib_patience=15
    ),
    "paper": ExperimentPreset(
        "paper", "paper", epochs=100, patience=10, T=100, calib_epochs=200, calib_patience=20
    ),
}

#: Dataset splits the experiment reads (the GrTj noisy/ufbg/udtg splits are not used).
NEEDED_SPLITS = (
    "train",
    "val",
    "clean",
    "noisy",
    "ufbg",
    "udtg",
    "insf_train",
    "grtj_train",
    "grtj_val",
    "grtj_clean",
)


@dataclass(frozen=True)
class Regime:
    """One training set-up: which splits train/validate, which models, which test sets."""

    name: str
    train: str
    val: str
    models: tuple[str, ...]
    tests: tuple[tuple[str, str], ...]  # (test-set name, split)
    extra: tuple[str, ...] = ()


REGIMES: tuple[Regime, ...] = (
    Regime(
        "sytj",
        "train",
        "val",
        MODELS,
        (("Clean", "clean"), ("Noisy", "noisy"), ("UfBg", "ufbg"), ("UdTg", "udtg")),
    ),
    Regime("insf", "insf_train", "val", MODELS, (("InSf", "clean"),)),
    Regime("grtj", "grtj_train", "grtj_val", MODELS, (("GrTj", "grtj_clean"),)),
    Regime(
        "grtj_velocity",
        "grtj_train",
        "grtj_val",
        BAYESIAN_MODELS,
        (("GrTj", "grtj_clean"),),
        extra=("velocity",),
    ),
)

_SINGLE_INPUTS = ("entropy", "mutual_info", "data_uncertainty")
_RESULT_KEYS = ("pred", "confidence", "entropy", "mutual_info", "data_uncertainty")


def _save_results(path: Path, fr: FrameResults) -> None:
    import io

    from core.atomic import write_bytes_atomic

    arrays = {k: getattr(fr, k) for k in _RESULT_KEYS}
    arrays.update({f"alt__{k}": v for k, v in fr.alternatives.items()})
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_bytes_atomic(path, buf.getvalue())


def _load_results(path: Path) -> FrameResults | None:
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None
    if any(k not in d for k in _RESULT_KEYS):
        return None
    alts = {k.removeprefix("alt__"): v for k, v in d.items() if k.startswith("alt__")}
    return FrameResults(**{k: d[k] for k in _RESULT_KEYS}, alternatives=alts)


def _display_path(path: str | None) -> str | None:
    """``path`` relative to the working folder when it lies below it (reports are shared;
    the machine's own folders are not theirs to show)."""
    if not path:
        return None
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return p.name


def _versions() -> dict[str, str]:
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("grasp-console", "torch", "numpy", "mujoco", "onnxruntime", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            continue
    return out


def _random_backbone(path: Path, seed: int, input_size: int) -> Path:
    """A randomly initialised MobileNetV2 checkpoint (smoke runs without trained weights)."""
    import torch

    from models.mobilenetv2 import mobilenet_v2
    from models.weights import save_checkpoint

    if not path.is_file():
        torch.manual_seed(seed)
        save_checkpoint(
            path,
            mobilenet_v2(num_classes=1000).state_dict(),
            input_size=input_size,
            meta={"source": "random initialisation", "seed": seed},
        )
    return path


def run_experiment(
    preset: ExperimentPreset,
    out: Path,
    *,
    seed: int = 0,
    backbone: str | None = None,
    dataset: Path | None = None,
    progress: bool = True,
    command: str = "",
    workers: int = 1,
    data_seed: int | None = None,
) -> dict[str, Any]:
    """dataset → features → train → calibrate → evaluate → metrics.json, figures, report.

    ``seed`` seeds training and the MC masks; ``data_seed`` (default: ``seed``) the dataset.

    ``out`` receives ``dataset/`` (unless ``dataset`` points elsewhere), ``runs/`` (one
    run folder per regime and model), ``results/`` (per-frame results per test set),
    ``metrics.json``, ``report.html`` and the PNGs. Each stage reuses what an earlier
    run with the same settings left there. ``backbone``: a checkpoint path, ``"random"``
    (random weights, a smoke test only) or None for the shipped default. ``workers``
    rendering processes for the dataset (the data does not depend on it).
    """
    import logging
    import time

    from tqdm import tqdm

    from core.atomic import write_json_atomic
    from core.errors import UserError
    from models.backbone import Backbone
    from models.report import write_report
    from sim import scene
    from sim.dataset import generate, load_split
    from sim.presets import get_preset

    log = logging.getLogger(__name__)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} exists and is not a folder; choose another --out")
    data_seed = int(seed if data_seed is None else data_seed)
    settings: dict[str, Any] = {
        "preset": preset.to_dict(),
        "seed": int(seed),
        "backbone": backbone or "default",
    }
    if data_seed != seed:  # older runs (one seed for both) keep their settings
        settings["data_seed"] = data_seed
    settings_path = out / "experiment.json"
    if settings_path.is_file():
        import json

        old = json.loads(settings_path.read_text()).get("settings")
        if old != settings:
            raise UserError(
                f"{out} holds an experiment with other settings ({old}); choose another --out "
                "or delete it"
            )
    elif out.is_dir() and any(out.iterdir()):
        raise UserError(
            f"{out} is not empty and holds no experiment; choose an empty or new --out folder"
        )
    ds_preset = get_preset(preset.dataset)
    # The backbone first: a missing checkpoint should fail before minutes of rendering.
    notes: list[str] = []
    bb_path: Path | None
    if backbone == "random":
        write_json_atomic(settings_path, {"settings": settings})  # before anything else
        bb_path = _random_backbone(out / "backbone-random.pt", seed, ds_preset.size)
        notes.append(
            "The backbone has random weights (--backbone random): a smoke test of the pipeline; "
            "the numbers say nothing about the method."
        )
    else:
        bb_path = Path(backbone) if backbone else None
    # A trained backbone runs at the size it was trained at (frames are resized to it):
    # its features are best at that scale (docs/backbone.md). Random weights have no such
    # size, so they run at the dataset's.
    input_size = ds_preset.size if backbone == "random" else None
    bb = Backbone.load(bb_path, input_size=input_size, runtime=preset.backbone_runtime)
    write_json_atomic(settings_path, {"settings": settings})
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    stages = tqdm(total=5, desc="experiment", unit="stage", disable=not progress)

    # 1. dataset
    stages.set_postfix_str("dataset")
    t0 = time.perf_counter()
    data_root = Path(dataset) if dataset is not None else out / "dataset"
    generate(
        data_root,
        ds_preset,
        seed=data_seed,
        splits=list(NEEDED_SPLITS),
        progress=progress,
        workers=workers,
    )
    timings["dataset"] = time.perf_counter() - t0
    stages.update()

    # 2. backbone features (cached beside the dataset by models.features)
    stages.set_postfix_str("features")
    t0 = time.perf_counter()
    from models.feature_set import FeatureSet, load_feature_set
    from models.train import TrainConfig, train_head

    feature_sets: dict[tuple[str, tuple[str, ...]], FeatureSet] = {}

    def fs_of(split: str, extra: tuple[str, ...] = ()) -> FeatureSet:
        key = (split, extra)
        if key not in feature_sets:
            feature_sets[key] = load_feature_set(data_root, split, backbone=bb, extra=extra)
        return feature_sets[key]

    for split in NEEDED_SPLITS:
        fs_of(split)
    timings["features"] = time.perf_counter() - t0
    stages.update()

    # 3.–4. train, calibrate, evaluate every regime
    stages.set_postfix_str("train + calibrate + evaluate")
    t0 = time.perf_counter()
    class_names = tuple(o.name for o in scene.DEFINED_TARGETS)
    results: dict[str, dict[str, FrameResults]] = {}
    extra_results: dict[str, FrameResults] = {}
    jobs = [(r, m) for r in REGIMES for m in r.models]
    # The heads and the calibration net are small: one thread beats several fighting
    # over two cores (and over other processes) by a wide margin.
    import torch

    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    bar = tqdm(jobs, desc="models", unit="run", disable=not progress)
    try:
        for regime, model in bar:
            bar.set_postfix_str(f"{regime.name}/{model}")
            paths = {
                name: out / "results" / regime.name / model / f"{name}.npz"
                for name, _ in regime.tests
            }
            cached = {name: _load_results(p) for name, p in paths.items()}
            if any(v is None for v in cached.values()):
                fresh = _train_and_evaluate(
                    regime,
                    model,
                    preset,
                    seed,
                    out / "runs" / regime.name / model,
                    bb,
                    fs_of,
                    class_names,
                    TrainConfig,
                    train_head,
                    progress,
                )
                for name, new in fresh.items():
                    _save_results(paths[name], new)
                    cached[name] = new
            for name, got in cached.items():
                if got is None:
                    raise RuntimeError(f"no results for {regime.name}/{model} on {name}")
                if regime.extra:
                    extra_results[model] = got
                else:
                    results.setdefault(name, {})[model] = got
    finally:
        torch.set_num_threads(torch_threads)
    timings["models"] = time.perf_counter() - t0
    stages.update()

    # 5. metrics, figures, report
    stages.set_postfix_str("metrics + report")
    t0 = time.perf_counter()
    labels_by_set: dict[str, dict[str, Any]] = {}
    for name, split in SET_SPLITS.items():
        lab = load_split(data_root, split).labels
        labels_by_set[name] = {
            k: lab[k] for k in ("trial", "target", "evident", "segment", "distance", "artifact")
        }
    orientation = [o.grasp_angle_deg for o in scene.DEFINED_TARGETS]
    run_info = {
        "preset": preset.name,
        "seed": int(seed),
        "data_seed": data_seed,
        "command": command,
        "versions": _versions(),
        "settings": preset.to_dict(),
        "dataset": str(data_root),
        "backbone": _display_path(bb.describe().get("source")) or "default",
        "backbone_id": bb.id,
        "T": preset.T,
    }
    metrics = compute_metrics(
        results,
        labels_by_set,
        orientation,
        extra_sensing=extra_results,
        run=run_info,
        notes=notes,
    )
    stages.update()
    figs = make_figures(out, results, labels_by_set, metrics)
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    metrics["run"]["seconds"] = {k: round(v, 1) for k, v in timings.items()}
    write_report(out, metrics, figs)
    stages.close()
    log.info("experiment %s done in %.0f s: %s", preset.name, timings["total"], out)
    return metrics


def _train_and_evaluate(
    regime: Regime,
    model: str,
    preset: ExperimentPreset,
    seed: int,
    run_dir: Path,
    bb: Any,
    fs_of: Any,
    class_names: tuple[str, ...],
    train_config: Any,
    train_head: Any,
    progress: bool,
) -> dict[str, FrameResults]:
    """Train (or reload) one run, calibrate it, fit the post-hoc baselines on the
    validation split and evaluate it on the regime's test sets."""
    from models.calibration import FastCalibrator, fit_calibrator
    from models.checkpoint import CheckpointError, RunConfig, load_run, save_calibrator, save_run
    from models.posthoc import IsotonicCalibration, TemperatureScaling, logits_from_probs
    from models.recognizer import BayesianRecognizer

    kind = model.lower()
    train_fs = fs_of(regime.train, regime.extra)
    val_fs = fs_of(regime.val, regime.extra)
    bayesian = model in BAYESIAN_MODELS
    try:
        run = load_run(
            run_dir, expect_kind=kind, expect_classes=class_names, require_calibrator=bayesian
        )
    except CheckpointError:
        cfg = train_config(model=kind, epochs=preset.epochs, patience=preset.patience, seed=seed)
        res = train_head(cfg, train_fs, val_fs, num_classes=len(class_names), progress=progress)
        config = RunConfig(
            head=res.head.spec,
            class_names=class_names,
            feature_dim=int(bb.feature_dim),
            backbone_id=bb.id,
            input_size=int(bb.input_size),
            extra=tuple(train_fs.extra_names),
            extra_dim=int(train_fs.extra_dim),
            T=preset.T,
            seed=seed,
            train={**cfg.to_dict(), "split": regime.train, "val_split": regime.val},
        )
        save_run(
            run_dir, config, res.head, metrics={"best_epoch": res.best_epoch, "best": res.best}
        )
        run = load_run(run_dir)
        if bayesian:
            # Not calibrated yet, on purpose: this pass makes the calibrator's training data,
            # so the recognizer's "no calibrator" warning is silenced here.
            import logging

            rec_log = logging.getLogger("models.recognizer")
            level = rec_log.level
            rec_log.setLevel(logging.ERROR)
            try:
                rec = BayesianRecognizer(run, T=preset.T, seed=seed)
            finally:
                rec_log.setLevel(level)
            ev = rec.evaluate_split(val_fs)
            cal, report = fit_calibrator(
                ev.uncertainties(),
                ev.target == val_fs.targets,
                raw_confidence=ev.confidence,
                epochs=preset.calib_epochs,
                patience=preset.calib_patience,
                seed=seed,
            )
            save_calibrator(run_dir, cal, report.to_dict())
            run = load_run(run_dir, require_calibrator=True)
    rec = BayesianRecognizer(run, T=preset.T, seed=seed)
    val = rec.evaluate_split(val_fs)
    val_ok = val.target == val_fs.targets
    ts = TemperatureScaling().fit(logits_from_probs(val.probs), val_fs.targets)
    iso = IsotonicCalibration().fit(val.confidence, val_ok)
    singles: dict[str, FastCalibrator] = {}
    if bayesian:
        u = val.uncertainties()
        for j, name in enumerate(_SINGLE_INPUTS):
            only = np.zeros_like(u)
            only[:, j] = u[:, j]  # the other two inputs are constant: they carry nothing
            cal1, _ = fit_calibrator(
                only,
                val_ok,
                epochs=preset.calib_epochs,
                patience=preset.calib_patience,
                seed=seed,
            )
            singles[name] = FastCalibrator(cal1)
    out: dict[str, FrameResults] = {}
    for name, split in regime.tests:
        test_fs = fs_of(split, regime.extra)
        ev = rec.evaluate_split(test_fs)
        alts = {
            "raw": ev.confidence,
            "temperature": ts.confidence(logits_from_probs(ev.probs)),
            "isotonic": iso.transform(ev.confidence),
        }
        if bayesian:
            u = ev.uncertainties()
            for j, name1 in enumerate(_SINGLE_INPUTS):
                only = np.zeros_like(u)
                only[:, j] = u[:, j]
                alts[f"calnet_{name1}"] = singles[name1](only)
        out[name] = FrameResults(
            pred=ev.target,
            confidence=ev.p_calibrated,
            entropy=ev.entropy,
            mutual_info=ev.mutual_info,
            data_uncertainty=ev.data_uncertainty,
            alternatives=alts,
        )
    return out
