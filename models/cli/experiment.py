"""``grasp experiment``: the paper's evaluation on the simulator, end to end."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Any

from core.cliargs import HelpFormatter, LazyChoices, add_seed
from core.errors import UserError
from models.catalog import BACKBONE_RUNTIMES


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="dataset → train → calibrate → evaluate → metrics.json + report.html",
        formatter_class=HelpFormatter,
        description=(
            "Reproduce the evaluation of Section IV on the simulator: render the dataset,\n"
            "extract backbone features, train BMLP, BGRU, MLP and GRU (full, insufficient\n"
            "and human-like training data, and with arm velocity), calibrate, evaluate on\n"
            "Clean, Noisy, UfBg, UdTg, GrTj and InSf, and write metrics.json, report.html\n"
            "and every figure as PNG into OUT. Re-running with the same settings resumes\n"
            "from the cached dataset, features, runs and per-frame results.\n\n"
            "examples:\n"
            "  grasp experiment --preset tiny --out runs/tiny --backbone random\n"
            "  grasp experiment --preset quick --out runs/quick --seed 1 --workers 2\n"
            "  grasp experiment --preset quick --out runs/quick3 --seeds 0,1,2   # mean ± sd\n"
            "  grasp experiment --preset quick --out runs/quick-int8 --runtime onnx-int8 \\\n"
            "      --dataset runs/quick/dataset   # the int8 backbone on the same frames\n"
            "  grasp experiment --preset paper --out runs/paper \\\n"
            "      --backbone models/checkpoints/backbone.pt\n"
            "  grasp experiment --preset quick --out runs/q3 --seeds 0,1,2 --ray auto\n"
            "  grasp experiment --sweep sweep.toml --out runs/sweep --ray HOST:6379\n\n"
            "--ray runs every unit (dataset split, features of a split, training run,\n"
            "calibration, evaluation) as a task on a Ray cluster (docs/cluster.md); the\n"
            "results are the same as without it.\n"
        ),
    )
    p.add_argument(
        "--preset",
        choices=LazyChoices("models.experiment.units", "EXPERIMENT_PRESETS"),
        metavar="PRESET",
        default=None,
        help="size of the run: tiny (smoke, <2 min), quick (<20 min; used when not given), paper",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    add_seed(p, help="seed of data, training and MC masks")
    p.add_argument(
        "--seeds",
        default=None,
        help="run once per seed (training and MC-mask seeds, e.g. 0,1,2; the dataset is "
        "rendered once with the first) into OUT/seed-N, then write the mean ± sd report "
        "into OUT",
    )
    p.add_argument(
        "--backbone",
        default=None,
        help="backbone checkpoint file, or 'random' for random weights (pipeline smoke "
        "test only); default: the shipped checkpoint",
    )
    p.add_argument(
        "--runtime",
        default=None,
        choices=BACKBONE_RUNTIMES,
        help="how the backbone runs for the features (default: the preset's; onnx-int8 "
        "compares the int8 backbone, docs/backbone.md)",
    )
    p.add_argument(
        "--dataset",
        type=Path,
        default=None,
        help="use (and complete) the dataset in this folder instead of OUT/dataset",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes rendering the dataset (same data for any number)",
    )
    p.add_argument(
        "--sweep",
        type=Path,
        default=None,
        help="run a sweep file (TOML: preset, seeds, backbones, models, calibrators; "
        "see docs/cluster.md) into OUT instead of one experiment",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the units on Ray: 'auto' (the cluster `ray start` runs here), 'local' "
        "(a private instance for this command) or a cluster address HOST:PORT; needs "
        "pip install 'grasp-console[cluster]'",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)

    c = subparsers.add_parser(
        "compare",
        help="where two runs of an experiment part: frames, features or training",
        formatter_class=HelpFormatter,
        description=(
            "Compare two runs of the same experiment (e.g. the same command on two machines)\n"
            "stage by stage: the dataset's frames, the backbone features, then every number\n"
            "of metrics.json and the claims' verdicts (docs/evaluation.md, Reproducibility).\n\n"
            "examples:\n"
            "  grasp compare runs/quick/seed-0 docs/results/quick/seed-0\n"
            "  grasp compare a/metrics.json b/metrics.json --json\n"
        ),
    )
    c.add_argument("a", type=Path, help="a run folder or its metrics.json")
    c.add_argument("b", type=Path, help="the other run folder or metrics.json")
    c.add_argument("--json", action="store_true", help="print JSON")
    c.set_defaults(func=_compare)


def _run(args: argparse.Namespace) -> int:
    from models.experiment.executor import make_executor
    from models.experiment.pipeline import EXPERIMENT_PRESETS, run_experiment
    from models.experiment.report import check_claims

    if args.sweep is not None:
        given = [
            f for f in ("preset", "seeds", "backbone", "dataset", "runtime") if getattr(args, f)
        ]
        if given or args.seed != 0:
            raise UserError(
                "--sweep takes the preset, seeds and backbones from the sweep file; leave out "
                + ", ".join(f"--{f}" for f in given or ["seed"])
            )
    preset = args.preset or "quick"

    if args.backbone not in (None, "random") and not Path(args.backbone).is_file():
        raise UserError(
            f"backbone checkpoint {args.backbone} does not exist; pass a checkpoint file, "
            "'random', or leave --backbone out for the shipped one"
        )
    if args.workers < 1:
        raise UserError(f"--workers must be at least 1; got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    command = "grasp " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""
    if args.sweep is not None:
        return _run_sweep(args, out, command)
    seeds = None
    if args.seeds is not None:
        from models.experiment.seeds import parse_seeds

        seeds = parse_seeds(args.seeds)
    executor = make_executor(args.ray)
    chosen = EXPERIMENT_PRESETS[preset]
    if args.runtime is not None:
        chosen = dataclasses.replace(chosen, backbone_runtime=args.runtime)
    if seeds is not None:
        return _run_seeds(args, chosen, seeds, out, command, executor)
    metrics = run_experiment(
        chosen,
        out,
        seed=args.seed,
        backbone=args.backbone,
        dataset=args.dataset,
        progress=not args.no_progress,
        command=command,
        workers=args.workers,
        executor=executor,
    )
    acc = metrics.get("accuracy", {})
    for ds, per in acc.items():
        row = "  ".join(
            f"{m} {100 * v:6.2f}" if v is not None and v == v else f"{m}    —  "
            for m, v in per.items()
        )
        print(f"accuracy {ds:6s} {row}")
    for c in check_claims(metrics):
        print(f"[{'PASS' if c.passed else 'FAIL'}] {c.name}")
    print(f"report: {out / 'report.html'}")
    return 0


def _run_seeds(
    args: argparse.Namespace,
    preset: Any,
    seeds: list[int],
    out: Path,
    command: str,
    executor: Any,
) -> int:
    from models.experiment.pipeline import run_seeds

    summary = run_seeds(
        preset,
        out,
        seeds,
        backbone=args.backbone,
        dataset=args.dataset,
        progress=not args.no_progress,
        command=command,
        workers=args.workers,
        executor=executor,
    )
    _print_summary(summary)
    print(f"report: {out / 'report.html'}")
    return 0


def _print_summary(summary: dict[str, Any], indent: str = "") -> None:
    for ds, per in summary["mean"].get("accuracy", {}).items():
        sd = summary["sd"]["accuracy"][ds]
        row = "  ".join(f"{m} {100 * v:6.2f}±{100 * sd[m]:.2f}" for m, v in per.items())
        print(f"{indent}accuracy {ds:6s} {row}")
    for c in summary["claims"]:
        print(
            f"{indent}[{'PASS' if c['passed'] else 'FAIL'}] {c['name']} "
            f"(held in {c['seeds_held']}/{c['seeds']} seeds; margin "
            f"{c['margin_mean']:+.4f} ± {c['margin_sd']:.4f})"
        )


def _run_sweep(args: argparse.Namespace, out: Path, command: str) -> int:
    import json

    from models.experiment.executor import make_executor
    from models.experiment.sweep import load_sweep, run_sweep

    sweep = load_sweep(args.sweep)  # a bad file fails before any cluster is joined
    doc = run_sweep(
        sweep,
        out,
        executor=make_executor(args.ray),
        progress=not args.no_progress,
        command=command,
        workers=args.workers,
    )
    for cell in doc["cells"]:
        print(f"{cell['backbone']} / {cell['calibrator']}: {out / cell['metrics']}")
        summary = json.loads((out / cell["metrics"]).read_text())
        _print_summary(summary, indent="  ")
    print(f"sweep: {out / 'sweep.json'}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    import json

    from models.experiment.reproducibility import compare_runs, format_comparison

    docs = []
    for given in (args.a, args.b):
        path = Path(given) / "metrics.json" if Path(given).is_dir() else Path(given)
        try:
            docs.append(json.loads(path.read_text()))
        except FileNotFoundError:
            raise UserError(f"{given}: no metrics.json there (a run folder or the file)") from None
        except json.JSONDecodeError as e:
            raise UserError(f"{path} is not valid JSON: {e}") from None
    result = compare_runs(docs[0], docs[1])
    print(json.dumps(result, indent=2) if args.json else format_comparison(result))
    return 0
