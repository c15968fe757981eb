"""The pipeline behind ``grasp experiment`` (Section IV on the simulator): dataset →
backbone features → train BMLP, BGRU, MLP, GRU → calibrate → evaluate on every test set →
metrics, figures, report.

:func:`plan_experiment` turns one experiment (a preset, a seed, a backbone) into its
units of work (:mod:`models.experiment.units`: each dataset split, each split's features,
each training run, each calibration, each evaluation), with the order they need; an
executor (:mod:`models.experiment.executor`: this process, or Ray tasks on a cluster) runs them; and
:func:`finish_experiment` reads the per-frame results they left and writes metrics.json,
the figures and report.html. Every unit caches its output in the experiment's folders,
so a re-run resumes from what is there, and runs planned together (:func:`run_seeds`, the
sweeps of :mod:`models.experiment.sweep`) share the units they have in common.

The metrics and figures computed from the per-frame results are :mod:`models.experiment.evaluation`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from core.errors import UserError
from models.experiment.evaluation import (
    LABEL_COLUMNS,
    SET_SPLITS,
    FrameResults,
    compute_metrics,
    make_figures,
)
from models.experiment.executor import Executor, LocalExecutor, Unit
from models.experiment.report import MODELS
from models.experiment.units import (
    EXPERIMENT_PRESETS,
    NEEDED_SPLITS,
    REGIMES,
    BackboneRef,
    ExperimentPreset,
    Regime,
    RunSpec,
    calibrate_run,
    evaluate_run,
    extract_split,
    load_results,
    random_backbone,
    recorded_seconds,
    recorded_split_seconds,
    render_split,
    robustness_path,
    robustness_run,
    train_run,
)

__all__ = [
    "CALIBRATORS",
    "EXPERIMENT_PRESETS",
    "REGIMES",
    "ExperimentPlan",
    "ExperimentPreset",
    "Regime",
    "finish_experiment",
    "merge_units",
    "plan_experiment",
    "run_experiment",
    "run_seeds",
]

log = logging.getLogger(__name__)

#: The headline confidence of the report: ``calnet`` (the paper's: the calibration
#: network for the Bayesian models, max softmax for the baselines), or one post-hoc
#: calibrator fitted on the validation split for every model.
CALIBRATORS = ("calnet", "temperature", "isotonic", "raw")


@dataclass
class ExperimentPlan:
    """One experiment, planned: where it works, what it runs, what it reports."""

    preset: ExperimentPreset
    work: Path  # runs/, results/, experiment.json (and metrics.json, report.html)
    seed: int
    data_seed: int
    data_root: Path
    backbone: BackboneRef
    backbone_label: str
    command: str
    notes: list[str]
    specs: list[RunSpec]
    units: list[Unit]
    started: float = field(default_factory=time.perf_counter)


def display_path(path: str | None) -> str | None:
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


def _check_models(models: Sequence[str]) -> tuple[str, ...]:
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        raise UserError(
            f"models must be among {', '.join(MODELS)} (at least one); got {list(models)}"
        )
    return tuple(m for m in MODELS if m in models)


def plan_experiment(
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
    models: Sequence[str] = MODELS,
) -> ExperimentPlan:
    """Check ``out``, load the backbone, start the dataset, and list the units left to
    run (see :func:`run_experiment` for the arguments). Units already done are left out
    (a run whose per-frame results are all there is not retrained)."""
    from core.atomic import write_json_atomic
    from models.backbone.extractor import Backbone
    from sim.dataset import SPLIT_INFO, generate, read_manifest
    from sim.presets import get_preset

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} exists and is not a folder; choose another --out")
    chosen = _check_models(models)
    data_seed = int(seed if data_seed is None else data_seed)
    settings: dict[str, Any] = {
        "preset": preset.to_dict(),
        "seed": int(seed),
        "backbone": backbone or "default",
    }
    if data_seed != seed:  # older runs (one seed for both) keep their settings
        settings["data_seed"] = data_seed
    if chosen != MODELS:  # a sweep over some of the models
        settings["models"] = list(chosen)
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
        bb_path = random_backbone(out / "backbone-random.pt", seed, ds_preset.size)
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
    ref = BackboneRef.of(bb, bb_path, input_size, preset.backbone_runtime)

    data_root = Path(dataset) if dataset is not None else out / "dataset"
    # The manifest now (a dataset of other settings fails here), the splits as units.
    generate(data_root, ds_preset, seed=data_seed, splits=[], progress=False, workers=workers)
    done = read_manifest(data_root).get("splits") or {}
    root = data_root.resolve()
    work = out.resolve()
    units: list[Unit] = []
    rendered: dict[str, str] = {}
    features: dict[str, str] = {}
    for split in NEEDED_SPLITS:
        after: tuple[str, ...] = ()
        if not (split in done and (data_root / split / SPLIT_INFO).is_file()):
            key = f"dataset:{root / split}"
            units.append(
                Unit(
                    key,
                    render_split,
                    (root, ds_preset.name, data_seed, split, workers, progress),
                    cpus=workers,
                )
            )
            rendered[split] = key
            after = (key,)
        key = f"features:{root / 'features' / ref.id / split}"
        units.append(
            Unit(key, extract_split, (root, split, ref, progress), cpus=ref.threads, after=after)
        )
        features[split] = key
    specs: list[RunSpec] = []
    for regime in REGIMES:
        for model in regime.models:
            if model not in chosen:
                continue
            spec = RunSpec(regime, model, preset, int(seed), work, root, ref, progress)
            specs.append(spec)
            if all(load_results(p) is not None for p in spec.result_paths().values()):
                continue
            run = spec.run_dir
            needs = (features[regime.train], features[regime.val])
            train = Unit(f"train:{run}", train_run, (spec,), after=needs)
            units.append(train)
            last = train.key
            if spec.bayesian:
                units.append(Unit(f"calibrate:{run}", calibrate_run, (spec,), after=(last,)))
                last = f"calibrate:{run}"
            tests = tuple(dict.fromkeys(features[split] for _, split in regime.tests))
            units.append(Unit(f"evaluate:{run}", evaluate_run, (spec,), after=(last, *tests)))
    # The corruption benchmark of the calibrated models trained on all data; it reads the
    # Clean and UfBg frames, and keeps its result when one of the same settings is there.
    bench = [s for s in specs if s.regime.name == REGIMES[0].name and s.bayesian]
    if bench:
        planned = {u.key for u in units}
        bench_after = [f"calibrate:{s.run_dir}" for s in bench] + [
            rendered[sp] for sp in ("clean", "ufbg") if sp in rendered
        ]
        runs = tuple((s.model, str(s.run_dir)) for s in bench)
        units.append(
            Unit(
                f"robustness:{work}",
                robustness_run,
                (work, root, ref, runs, preset, int(seed), progress),
                cpus=ref.threads,
                after=tuple(k for k in bench_after if k in planned),
            )
        )
    return ExperimentPlan(
        preset=preset,
        work=out,
        seed=int(seed),
        data_seed=data_seed,
        data_root=data_root,
        backbone=ref,
        backbone_label=display_path(bb.describe().get("source")) or "default",
        command=command,
        notes=notes,
        specs=specs,
        units=units,
    )


def merge_units(plans: Iterable[ExperimentPlan]) -> list[Unit]:
    """The units of several plans, each once (a shared dataset split or feature cache is
    made by one unit), in an order that keeps every unit after what it needs."""
    out: dict[str, Unit] = {}
    for plan in plans:
        for u in plan.units:
            out.setdefault(u.key, u)
    return list(out.values())


def _headline(fr: FrameResults, calibrator: str) -> FrameResults:
    if calibrator == "calnet":
        return fr
    if calibrator not in fr.alternatives:
        raise RuntimeError(f"the per-frame results hold no {calibrator!r} confidence")
    return replace(fr, confidence=fr.alternatives[calibrator])


def finish_experiment(
    plan: ExperimentPlan,
    unit_results: Mapping[str, Any] | None = None,
    *,
    report_dir: Path | None = None,
    calibrator: str = "calnet",
) -> dict[str, Any]:
    """Read the per-frame results of ``plan``'s runs and write metrics.json, the figures
    and report.html into ``report_dir`` (default: the experiment's folder).

    ``calibrator`` picks the headline confidence (:data:`CALIBRATORS`). ``unit_results``
    (the executor's, by unit key) are not needed: ``run.seconds`` comes from the records
    the units keep beside their outputs (:func:`_stage_seconds`).
    """
    from models.experiment.report import write_report
    from models.experiment.reproducibility import run_digests
    from sim import scene
    from sim.dataset import load_split

    if calibrator not in CALIBRATORS:
        raise UserError(f"calibrator must be one of {', '.join(CALIBRATORS)}; got {calibrator!r}")
    t0 = time.perf_counter()
    results: dict[str, dict[str, FrameResults]] = {}
    extra_results: dict[str, FrameResults] = {}
    for spec in plan.specs:
        for name, path in spec.result_paths().items():
            got = load_results(path)
            if got is None:
                raise RuntimeError(f"no results for {spec.regime.name}/{spec.model} on {name}")
            got = _headline(got, calibrator)
            if spec.regime.extra:
                extra_results[spec.model] = got
            else:
                results.setdefault(name, {})[spec.model] = got
    labels_by_set: dict[str, dict[str, Any]] = {}
    for name, split in SET_SPLITS.items():
        lab = load_split(plan.data_root, split).labels
        labels_by_set[name] = {k: lab[k] for k in LABEL_COLUMNS}
    orientation = [o.grasp_angle_deg for o in scene.DEFINED_TARGETS]
    run_info: dict[str, Any] = {
        "preset": plan.preset.name,
        "seed": plan.seed,
        "data_seed": plan.data_seed,
        "command": plan.command,
        "versions": _versions(),
        "settings": plan.preset.to_dict(),
        "dataset": str(plan.data_root),
        "backbone": plan.backbone_label,
        "backbone_id": plan.backbone.id,
        "T": plan.preset.T,
        "digests": run_digests(plan.data_root, plan.backbone.id),
    }
    if calibrator != "calnet":
        run_info["calibrator"] = calibrator
    metrics = compute_metrics(
        results,
        labels_by_set,
        orientation,
        extra_sensing=extra_results,
        run=run_info,
        notes=plan.notes,
    )
    out = Path(report_dir) if report_dir is not None else plan.work
    out.mkdir(parents=True, exist_ok=True)
    figs = make_figures(out, results, labels_by_set, metrics)
    figs.update(_robustness(plan, metrics, out))
    timings = _stage_seconds(plan)
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - plan.started
    metrics["run"]["seconds"] = {k: round(v, 1) for k, v in timings.items()}
    write_report(out, metrics, figs)
    return metrics


def _robustness(plan: ExperimentPlan, metrics: dict[str, Any], out: Path) -> dict[str, Path]:
    """The corruption benchmark's summary into ``metrics["robustness"]`` and its figure
    (nothing when the experiment has no benchmark result)."""
    import json

    from models.experiment.figures import plot_robustness
    from models.experiment.robustness import summarize

    path = robustness_path(plan.work)
    if not path.is_file():
        return {}
    summary = summarize(json.loads(path.read_text()))
    metrics["robustness"] = summary
    if not summary.get("models"):
        return {}
    return {"robustness": plot_robustness(out / "robustness.png", summary)}


def _stage_seconds(plan: ExperimentPlan) -> dict[str, float]:
    """Seconds per stage, whenever its work was done: what the records beside the outputs
    say (the dataset manifest, the feature cache, each run's metrics.json and
    evaluate.json), so a resumed run, which plans no unit for complete work, still
    reports what every stage cost."""
    out = {"dataset": 0.0, "features": 0.0, "models": 0.0}
    for split in NEEDED_SPLITS:
        rendered, extracted = recorded_split_seconds(plan.data_root, split, plan.backbone.id)
        out["dataset"] += rendered
        out["features"] += extracted
    out["models"] = sum(recorded_seconds(spec) for spec in plan.specs)
    return out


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
    executor: Executor | None = None,
) -> dict[str, Any]:
    """dataset → features → train → calibrate → evaluate → metrics.json, figures, report.

    ``seed`` seeds training and the MC masks; ``data_seed`` (default: ``seed``) the dataset.

    ``out`` receives ``dataset/`` (unless ``dataset`` points elsewhere), ``runs/`` (one
    run folder per regime and model), ``results/`` (per-frame results per test set),
    ``metrics.json``, ``report.html`` and the PNGs. Each stage reuses what an earlier
    run with the same settings left there. ``backbone``: a checkpoint path, ``"random"``
    (random weights, a smoke test only) or None for the shipped default. ``workers``
    rendering processes for the dataset (the data does not depend on it). ``executor``
    runs the units (default: this process, one after the other).
    """
    plan = plan_experiment(
        preset,
        out,
        seed=seed,
        backbone=backbone,
        dataset=dataset,
        progress=progress,
        command=command,
        workers=workers,
        data_seed=data_seed,
    )
    ran = (executor or LocalExecutor()).run(plan.units, progress=progress)
    metrics = finish_experiment(plan, ran)
    total = metrics["run"]["seconds"]["total"]
    log.info("experiment %s done in %.0f s: %s", preset.name, total, out)
    return metrics


def run_seeds(
    preset: ExperimentPreset,
    out: Path,
    seeds: Sequence[int],
    *,
    backbone: str | None = None,
    dataset: Path | None = None,
    progress: bool = True,
    command: str = "",
    workers: int = 1,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """One experiment per seed into ``OUT/seed-N`` (the dataset shared, rendered with the
    first seed), their units run together, then the mean ± sd summary into ``OUT``."""
    from models.experiment.seeds import summarize_seeds

    out = Path(out)
    data = Path(dataset) if dataset is not None else out / "dataset"
    plans = [
        plan_experiment(
            preset,
            out / f"seed-{s}",
            seed=s,
            data_seed=seeds[0],
            backbone=backbone,
            dataset=data,
            progress=progress,
            command=command,
            workers=workers,
        )
        for s in seeds
    ]
    ran = (executor or LocalExecutor()).run(merge_units(plans), progress=progress)
    per_seed = {p.seed: finish_experiment(p, ran) for p in plans}
    return summarize_seeds(out, per_seed)
