"""The pipeline behind ``grasp experiment`` (Section IV on the simulator): dataset →
backbone features → train BMLP, BGRU, MLP, GRU → calibrate → evaluate on every test set →
metrics, figures, report. Every stage caches its output under the run folder, so a re-run
resumes from what is there.

The metrics and figures computed from the per-frame results are :mod:`models.evaluation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.evaluation import SET_SPLITS, FrameResults, compute_metrics, make_figures
from models.report import BAYESIAN_MODELS, MODELS

__all__ = ["EXPERIMENT_PRESETS", "REGIMES", "ExperimentPreset", "Regime", "run_experiment"]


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
    from models.train import FeatureSet, TrainConfig, load_feature_set, train_head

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
