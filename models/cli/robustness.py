"""``grasp robustness``: the corruption benchmark of calibrated recognizers."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from core.cliargs import HelpFormatter, add_seed, comma_list, positive_int
from core.errors import UserError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "robustness",
        help="corruption benchmark: accuracy, ECE, AUROC and confident errors under "
        "camera corruptions",
        formatter_class=HelpFormatter,
        description=(
            "Run calibrated Bayesian recognizers over the Clean and UfBg test frames under\n"
            "camera corruptions (JPEG, Gaussian and shot noise, gamma, exposure, white\n"
            "balance, defocus and motion blur, low resolution, vignetting, occlusion), each\n"
            "at severities 1-5, and write robustness.json into OUT: per model, set,\n"
            "corruption and severity the accuracy, ECE, AUROC of p̂ for the errors, the\n"
            "confident-error rate (wrong with p̂ ≥ θ) and the acting rate (right with\n"
            "p̂ ≥ θ) at θ = 0.5 and 0.8, on all frames and on the evident ones. Prints the\n"
            "evident-frame summary. Runs given together share the backbone features.\n\n"
            "examples:\n"
            "  grasp sim dataset --preset paper --seed 0 --splits clean,ufbg --out data/paper\n"
            "  grasp robustness --run models/checkpoints/bmlp --run models/checkpoints/bgru \\\n"
            "      --data data/paper --out runs/robustness\n"
            "  grasp robustness --run runs/bmlp --corruptions jpeg,gaussian_noise \\\n"
            "      --severities 4,5 --trials 8\n"
        ),
    )
    p.add_argument(
        "--run",
        action="append",
        required=True,
        type=Path,
        metavar="RUN",
        help="run folder of a calibrated BMLP or BGRU (repeat for several)",
    )
    p.add_argument(
        "--data",
        type=Path,
        default=Path("data/paper"),
        help="dataset folder holding the clean and ufbg splits",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs/robustness"),
        help="output folder (robustness.json is written into it)",
    )
    p.add_argument(
        "--corruptions",
        default=None,
        help="comma-separated subset (default: every corruption; names in docs/recognition.md)",
    )
    p.add_argument("--severities", default="1,2,3,4,5", help="comma-separated, from 1 to 5")
    p.add_argument("--sets", default="Clean,UfBg", help="test sets, comma-separated")
    p.add_argument(
        "--trials",
        type=_non_negative,
        default=16,
        help="whole trials per test set, the same number per target (0: every trial)",
    )
    p.add_argument(
        "--features-cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep each condition's backbone features in DIR and reuse them on the same "
        "sample (a later run of other heads or calibrators skips the backbone)",
    )
    p.add_argument("--T", type=positive_int, default=100, help="Monte-Carlo samples")
    add_seed(p, help="seed of the trial sample, the corruptions and the MC masks")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _non_negative(v: str) -> int:
    try:
        n = int(v)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer") from e
    if n < 0:
        raise argparse.ArgumentTypeError(f"{v} must be >= 0")
    return n


def _severities(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in comma_list(text))
    except ValueError:
        raise UserError(
            f"--severities must be integers from 1 to 5, e.g. 4,5; got {text!r}"
        ) from None


def _run(args: argparse.Namespace) -> int:
    from core.atomic import write_json_atomic
    from models.experiment.report import jsonable
    from models.experiment.robustness import (
        RESULT_FILE,
        BenchmarkModel,
        RobustnessConfig,
        format_table,
        run_benchmark,
        summarize,
    )

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder; choose another")
    kwargs: dict[str, Any] = {}
    if args.corruptions is not None:
        kwargs["corruptions"] = comma_list(args.corruptions)
    cfg = RobustnessConfig(
        severities=_severities(args.severities),
        sets=comma_list(args.sets),
        trials=args.trials or None,
        seed=args.seed,
        T=args.T,
        **kwargs,
    )
    command = "grasp " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""
    doc = run_benchmark(
        [BenchmarkModel(r) for r in args.run],
        args.data,
        cfg,
        progress=not args.no_progress,
        command=command,
        features_cache=args.features_cache,
    )
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULT_FILE
    write_json_atomic(path, jsonable(doc))
    print(format_table(summarize(doc)))
    print(f"wrote {path}")
    return 0
