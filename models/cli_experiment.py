"""``grasp experiment``: the paper's evaluation on the simulator, end to end."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from core.cliargs import HelpFormatter, LazyChoices, add_seed
from core.errors import UserError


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
            "  grasp experiment --preset paper --out runs/paper \\\n"
            "      --backbone models/checkpoints/backbone.pt\n"
        ),
    )
    p.add_argument(
        "--preset",
        choices=LazyChoices("models.experiment", "EXPERIMENT_PRESETS"),
        metavar="PRESET",
        default="quick",
        help="size of the run: tiny (smoke, <2 min), quick (<20 min), paper",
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
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from models.experiment import EXPERIMENT_PRESETS, run_experiment
    from models.report import check_claims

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
    if args.seeds is not None:
        return _run_seeds(args, out, command)
    metrics = run_experiment(
        EXPERIMENT_PRESETS[args.preset],
        out,
        seed=args.seed,
        backbone=args.backbone,
        dataset=args.dataset,
        progress=not args.no_progress,
        command=command,
        workers=args.workers,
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


def _run_seeds(args: argparse.Namespace, out: Path, command: str) -> int:
    from models.experiment import EXPERIMENT_PRESETS, run_experiment
    from models.seeds import parse_seeds, summarize_seeds

    seeds = parse_seeds(args.seeds)
    dataset = args.dataset if args.dataset is not None else out / "dataset"
    per_seed = {}
    for s in seeds:
        per_seed[s] = run_experiment(
            EXPERIMENT_PRESETS[args.preset],
            out / f"seed-{s}",
            seed=s,
            data_seed=seeds[0],
            backbone=args.backbone,
            dataset=dataset,
            progress=not args.no_progress,
            command=command,
            workers=args.workers,
        )
    summary = summarize_seeds(out, per_seed)
    for ds, per in summary["mean"].get("accuracy", {}).items():
        sd = summary["sd"]["accuracy"][ds]
        row = "  ".join(f"{m} {100 * v:6.2f}±{100 * sd[m]:.2f}" for m, v in per.items())
        print(f"accuracy {ds:6s} {row}")
    for c in summary["claims"]:
        print(
            f"[{'PASS' if c['passed'] else 'FAIL'}] {c['name']} "
            f"(held in {c['seeds_held']}/{c['seeds']} seeds; margin "
            f"{c['margin_mean']:+.4f} ± {c['margin_sd']:.4f})"
        )
    print(f"report: {out / 'report.html'}")
    return 0
