"""The units of work of ``grasp experiment``, and the sizes and regimes they run.

Each unit is a plain function of picklable arguments that reads its inputs from, and
writes its output to, the experiment's folders, and does nothing when that output is
already there and valid (so a re-run resumes, and a retried task computes nothing twice).
Each returns the seconds it spent; what making an output took is kept beside it (the
dataset manifest, the feature cache, the run's metrics.json, ``evaluate.json``) and read
back by :func:`recorded_split_seconds` and :func:`recorded_seconds`, so a resumed
experiment still reports what every stage cost (0 for outputs older than those records):

==================  ================================================  ==================
unit                output                                            after
==================  ================================================  ==================
:func:`render_split`      ``DATASET/<split>/`` + its manifest entry        —
:func:`extract_split`     ``DATASET/features/<backbone id>/<split>.npy``    render
:func:`train_run`         ``WORK/runs/<regime>/<model>/head.pt``            features
:func:`calibrate_run`     ``…/calibrator.pt`` (Bayesian models only)        train
:func:`evaluate_run`      ``WORK/results/<regime>/<model>/<set>.npz``       calibrate
:func:`robustness_run`    ``WORK/results/robustness.json``                  calibrate
==================  ================================================  ==================

``robustness_run`` is the corruption benchmark (:mod:`models.experiment.robustness`) of
the Bayesian models trained on all data, at the preset's size (:data:`ROBUSTNESS_SIZES`).

``evaluate_run`` also fits the post-hoc baselines (temperature scaling, isotonic
regression, single-input calibration nets) on the validation split: they are cheap and
only its results use them. :mod:`models.experiment.pipeline` plans the units and hands them to an
executor (:mod:`models.experiment.executor`).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.atomic import write_json_atomic
from models.experiment.report import BAYESIAN_MODELS, MODELS

if TYPE_CHECKING:  # the metrics (and matplotlib) load only when results are read
    from models.experiment.evaluation import FrameResults

__all__ = [
    "EXPERIMENT_PRESETS",
    "NEEDED_SPLITS",
    "REGIMES",
    "BackboneRef",
    "ExperimentPreset",
    "Regime",
    "RunSpec",
    "calibrate_run",
    "evaluate_run",
    "extract_split",
    "load_results",
    "recorded_seconds",
    "recorded_split_seconds",
    "render_split",
    "robustness_run",
    "train_run",
]

log = logging.getLogger(__name__)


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

#: The corruption benchmark of each preset: every corruption at these severities, on this
#: many trials per test set (and only their last frames where ``tail_frames`` is set). The
#: smaller presets run severity 5 on the end of one reach per set: a check of the plumbing
#: that costs seconds, not a measurement. ``threads``: the backbone's for this unit (None:
#: the experiment's); on batches of a few frames one thread beats a pool whose threads
#: wait for each other on every layer (10× on a loaded 2-core machine: 3 s against 31 s
#: for the tiny preset).
ROBUSTNESS_SIZES: dict[str, dict[str, Any]] = {
    "tiny": {"severities": (5,), "trials": 1, "tail_frames": 4, "threads": 1},
    "quick": {"severities": (5,), "trials": 1, "tail_frames": 4, "threads": 1},
    "paper": {"severities": (1, 2, 3, 4, 5), "trials": 16, "tail_frames": None, "threads": None},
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


# ----------------------------------------------------------------------- the backbone


@dataclass(frozen=True)
class BackboneRef:
    """How to load the experiment's backbone, and what its features are keyed by.

    Units get this instead of the loaded network: a unit that finds the features in the
    cache never loads the weights (see :class:`LazyBackbone`).
    """

    path: str | None  # None: the shipped default
    input_size: int | None  # None: the size the checkpoint was trained at
    runtime: str
    id: str
    feature_dim: int
    size: int  # the input size in effect
    # Intra-op threads of every extraction (the CPUs a features unit declares): the same
    # on every machine, so that no machine runs more threads than it was given.
    threads: int

    @classmethod
    def of(cls, bb: Any, path: Path | None, input_size: int | None, runtime: str) -> BackboneRef:
        return cls(
            path=str(Path(path).resolve()) if path is not None else None,
            input_size=input_size,
            runtime=runtime,
            id=str(bb.id),
            feature_dim=int(bb.feature_dim),
            size=int(bb.input_size),
            threads=int(bb.threads),
        )

    def load(self) -> Any:
        from models.backbone.extractor import Backbone

        bb = Backbone.load(
            Path(self.path) if self.path else None,
            input_size=self.input_size,
            runtime=self.runtime,
            threads=self.threads,
        )
        if bb.id != self.id:
            raise RuntimeError(
                f"backbone {self.path or 'default'} has id {bb.id} here, {self.id} where the "
                "experiment was planned: every machine needs the same checkpoint file"
            )
        return bb


class LazyBackbone:
    """A backbone that loads its weights on the first frame it has to encode."""

    def __init__(self, ref: BackboneRef) -> None:
        self.ref = ref
        self._bb: Any = None

    @property
    def id(self) -> str:
        return self.ref.id

    @property
    def feature_dim(self) -> int:
        return self.ref.feature_dim

    @property
    def input_size(self) -> int:
        return self.ref.size

    def features(self, rgb_batch: np.ndarray) -> np.ndarray:
        if self._bb is None:
            self._bb = self.ref.load()
        out: np.ndarray = self._bb.features(rgb_batch)
        return out


def random_backbone(path: Path, seed: int, input_size: int) -> Path:
    """A randomly initialised MobileNetV2 checkpoint (smoke runs without trained weights)."""
    import torch

    from models.backbone.mobilenetv2 import mobilenet_v2
    from models.backbone.weights import save_checkpoint

    if not path.is_file():
        torch.manual_seed(seed)
        save_checkpoint(
            path,
            mobilenet_v2(num_classes=1000).state_dict(),
            input_size=input_size,
            meta={"source": "random initialisation", "seed": seed},
        )
    return path


# -------------------------------------------------------------------- per-frame results


def save_results(path: Path, fr: FrameResults) -> None:
    import io

    from core.atomic import write_bytes_atomic

    arrays = {k: getattr(fr, k) for k in _RESULT_KEYS}
    arrays.update({f"alt__{k}": v for k, v in fr.alternatives.items()})
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_bytes_atomic(path, buf.getvalue())


def load_results(path: Path) -> FrameResults | None:
    from models.experiment.evaluation import FrameResults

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


# ---------------------------------------------------------------------------- the units

#: Beside a run's per-frame results: how long evaluating it took.
EVALUATE_RECORD = "evaluate.json"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        loaded = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return loaded if isinstance(loaded, dict) else {}


def recorded_seconds(spec: RunSpec) -> float:
    """What training, calibrating and evaluating the run of ``spec`` took, from the
    records beside its outputs (0 for a step without a record)."""
    from models.inference.checkpoint import METRICS_FILE

    metrics = _read_json(spec.run_dir / METRICS_FILE)
    return (
        _seconds(metrics.get("seconds"))
        + _seconds((metrics.get("calibration") or {}).get("seconds"))
        + _seconds(_read_json(spec.result_dir / EVALUATE_RECORD).get("seconds"))
    )


def recorded_split_seconds(data_root: Path, split: str, backbone_id: str) -> tuple[float, float]:
    """What rendering ``split`` and extracting its features with ``backbone_id`` took, from
    the manifest and the feature cache (0 for a step without a record)."""
    from models.backbone.features import cache_paths
    from sim.dataset import read_manifest

    entry = (read_manifest(data_root).get("splits") or {}).get(split) or {}
    meta = _read_json(cache_paths(data_root, split, backbone_id)[1])
    return _seconds(entry.get("seconds")), _seconds(meta.get("seconds"))


def _seconds(recorded: Any) -> float:
    """A recorded duration, or 0 when there is no valid one."""
    if isinstance(recorded, int | float) and not isinstance(recorded, bool) and recorded >= 0:
        return float(recorded)
    return 0.0


def render_split(
    data_root: Path, dataset_preset: str, seed: int, split: str, workers: int, progress: bool
) -> float:
    """Render one dataset split (kept when complete); returns the seconds it took."""
    from sim.dataset import generate
    from sim.presets import get_preset

    t0 = time.perf_counter()
    generate(
        data_root,
        get_preset(dataset_preset),
        seed=seed,
        splits=[split],
        progress=progress,
        workers=workers,
    )
    return time.perf_counter() - t0


def extract_split(data_root: Path, split: str, backbone: BackboneRef, progress: bool) -> float:
    """The backbone features of one split, into the feature cache; returns the seconds."""
    from models.backbone.features import extract_features

    t0 = time.perf_counter()
    extract_features(data_root, split, LazyBackbone(backbone), progress=progress)
    return time.perf_counter() - t0


@dataclass(frozen=True)
class RunSpec:
    """One training run of the experiment: a model trained in a regime with a seed."""

    regime: Regime
    model: str
    preset: ExperimentPreset
    seed: int
    work: Path  # the experiment's folder: runs/ and results/ are below it
    data_root: Path
    backbone: BackboneRef
    progress: bool = False

    @property
    def run_dir(self) -> Path:
        return self.work / "runs" / self.regime.name / self.model

    @property
    def result_dir(self) -> Path:
        return self.work / "results" / self.regime.name / self.model

    def result_paths(self) -> dict[str, Path]:
        return {name: self.result_dir / f"{name}.npz" for name, _ in self.regime.tests}

    @property
    def bayesian(self) -> bool:
        return self.model in BAYESIAN_MODELS


def _class_names() -> tuple[str, ...]:
    from sim import scene

    return tuple(o.name for o in scene.DEFINED_TARGETS)


@contextmanager
def _one_thread() -> Iterator[None]:
    """The heads and the calibration net are small: one thread beats several fighting
    over two cores (and over other processes) by a wide margin."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _features(spec: RunSpec, split: str) -> Any:
    from models.inference.feature_set import load_feature_set

    return load_feature_set(
        spec.data_root,
        split,
        backbone=LazyBackbone(spec.backbone),
        extra=spec.regime.extra,
        progress=spec.progress,
    )


def train_run(spec: RunSpec) -> float:
    """Train the head of one run (kept when a valid one is there); returns the seconds."""
    from models.inference.checkpoint import CheckpointError, RunConfig, load_run, save_run
    from models.training.train import TrainConfig, train_head

    t0 = time.perf_counter()
    class_names = _class_names()
    kind = spec.model.lower()
    try:
        load_run(spec.run_dir, expect_kind=kind, expect_classes=class_names)
        return time.perf_counter() - t0
    except CheckpointError:
        pass
    with _one_thread():
        train_fs = _features(spec, spec.regime.train)
        val_fs = _features(spec, spec.regime.val)
        p = spec.preset
        cfg = TrainConfig(model=kind, epochs=p.epochs, patience=p.patience, seed=spec.seed)
        res = train_head(
            cfg, train_fs, val_fs, num_classes=len(class_names), progress=spec.progress
        )
    config = RunConfig(
        head=res.head.spec,
        class_names=class_names,
        feature_dim=spec.backbone.feature_dim,
        backbone_id=spec.backbone.id,
        input_size=spec.backbone.size,
        extra=tuple(train_fs.extra_names),
        extra_dim=int(train_fs.extra_dim),
        T=p.T,
        seed=spec.seed,
        train={**cfg.to_dict(), "split": spec.regime.train, "val_split": spec.regime.val},
    )
    seconds = time.perf_counter() - t0
    save_run(
        spec.run_dir,
        config,
        res.head,
        metrics={"best_epoch": res.best_epoch, "best": res.best, "seconds": round(seconds, 2)},
    )
    return seconds


def calibrate_run(spec: RunSpec) -> float:
    """Fit the calibration network of a Bayesian run on its validation split (kept when
    there); returns the seconds."""
    from models.inference.calibration import fit_calibrator
    from models.inference.checkpoint import CheckpointError, load_run, save_calibrator
    from models.inference.recognizer import BayesianRecognizer

    t0 = time.perf_counter()
    try:
        load_run(spec.run_dir, require_calibrator=True)
        return time.perf_counter() - t0
    except CheckpointError:
        run = load_run(spec.run_dir)
    p = spec.preset
    with _one_thread():
        val_fs = _features(spec, spec.regime.val)
        # Not calibrated yet, on purpose: this pass makes the calibrator's training data,
        # so the recognizer's "no calibrator" warning is silenced here.
        rec_log = logging.getLogger("models.inference.recognizer")
        level = rec_log.level
        rec_log.setLevel(logging.ERROR)
        try:
            rec = BayesianRecognizer(run, T=p.T, seed=spec.seed)
        finally:
            rec_log.setLevel(level)
        ev = rec.evaluate_split(val_fs)
        cal, report = fit_calibrator(
            ev.uncertainties(),
            ev.target == val_fs.targets,
            raw_confidence=ev.confidence,
            epochs=p.calib_epochs,
            patience=p.calib_patience,
            seed=spec.seed,
        )
    seconds = time.perf_counter() - t0
    save_calibrator(spec.run_dir, cal, {**report.to_dict(), "seconds": round(seconds, 2)})
    return seconds


def evaluate_run(spec: RunSpec) -> float:
    """Per-frame results of one run on its regime's test sets (kept when there), with the
    post-hoc baselines fitted on the validation split; returns the seconds."""
    from models.experiment.evaluation import FrameResults
    from models.inference.calibration import FastCalibrator, fit_calibrator
    from models.inference.checkpoint import load_run
    from models.inference.recognizer import BayesianRecognizer
    from models.training.posthoc import IsotonicCalibration, TemperatureScaling, logits_from_probs

    t0 = time.perf_counter()
    paths = spec.result_paths()
    record = spec.result_dir / EVALUATE_RECORD
    if all(load_results(path) is not None for path in paths.values()):
        return time.perf_counter() - t0
    p = spec.preset
    bayesian = spec.bayesian
    with _one_thread():
        run = load_run(spec.run_dir, require_calibrator=bayesian)
        val_fs = _features(spec, spec.regime.val)
        rec = BayesianRecognizer(run, T=p.T, seed=spec.seed)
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
                    epochs=p.calib_epochs,
                    patience=p.calib_patience,
                    seed=spec.seed,
                )
                singles[name] = FastCalibrator(cal1)
        for name, split in spec.regime.tests:
            ev = rec.evaluate_split(_features(spec, split))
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
            save_results(
                paths[name],
                FrameResults(
                    pred=ev.target,
                    confidence=ev.p_calibrated,
                    entropy=ev.entropy,
                    mutual_info=ev.mutual_info,
                    data_uncertainty=ev.data_uncertainty,
                    alternatives=alts,
                ),
            )
    seconds = time.perf_counter() - t0
    write_json_atomic(record, {"seconds": round(seconds, 2)})
    return seconds


def robustness_config(preset: ExperimentPreset, seed: int) -> Any:
    """The :class:`models.experiment.robustness.RobustnessConfig` of ``preset``."""
    from models.experiment.robustness import RobustnessConfig

    size = ROBUSTNESS_SIZES.get(preset.name, ROBUSTNESS_SIZES["paper"])
    return RobustnessConfig(
        severities=tuple(size["severities"]),
        trials=size["trials"],
        tail_frames=size["tail_frames"],
        seed=int(seed),
        T=preset.T,
    )


def robustness_path(work: Path) -> Path:
    from models.experiment.robustness import RESULT_FILE

    return Path(work) / "results" / RESULT_FILE


def robustness_run(
    work: Path,
    data_root: Path,
    backbone: BackboneRef,
    runs: tuple[tuple[str, str], ...],
    preset: ExperimentPreset,
    seed: int,
    progress: bool,
) -> float:
    """The corruption benchmark of ``runs`` (model name, run folder) on the experiment's
    Clean and UfBg frames (kept when one with the same settings is there); returns the
    seconds."""
    from dataclasses import replace

    from models.experiment.report import jsonable
    from models.experiment.robustness import BenchmarkModel, run_benchmark

    t0 = time.perf_counter()
    cfg = robustness_config(preset, seed)
    threads = ROBUSTNESS_SIZES.get(preset.name, ROBUSTNESS_SIZES["paper"])["threads"]
    if threads is not None:
        backbone = replace(backbone, threads=int(threads))
    path = robustness_path(work)
    old = _read_json(path)
    if old.get("config") == jsonable(cfg.to_dict()) and sorted(old.get("models") or {}) == sorted(
        name for name, _ in runs
    ):
        return time.perf_counter() - t0
    with _one_thread():
        doc = run_benchmark(
            [BenchmarkModel(Path(run), name) for name, run in runs],
            data_root,
            cfg,
            backbone=LazyBackbone(backbone),
            progress=progress,
        )
    write_json_atomic(path, jsonable(doc))
    return time.perf_counter() - t0
