"""``grasp sim dataset``: parse the options and call :func:`sim.dataset.generate.generate`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from core.cliargs import HelpFormatter, add_seed
from core.errors import UserError
from sim.presets import ALL_SPLITS, PRESETS, get_preset


def add_parser(subparsers: Any) -> None:
    """Add ``dataset`` to the ``grasp sim`` subcommands."""
    p = subparsers.add_parser(
        "dataset",
        help="render the training/validation/test datasets",
        formatter_class=HelpFormatter,
        description=(
            "Render the SyTj, GrTj and InSf splits of the paper (Section IV-B) into DIR.\n"
            "A split is written atomically; re-running with the same settings resumes.\n\n"
            "examples:\n"
            "  grasp sim dataset --preset tiny --out data/tiny\n"
            "  grasp sim dataset --preset quick --out data/quick --seed 1 --size 112\n"
            "  grasp sim dataset --preset paper --out data/paper --splits train,val,clean\n"
            "  grasp sim dataset --preset paper --out data/paper --workers 2\n"
            "  grasp sim dataset --preset tiny --out data/tiny --overwrite\n"
        ),
    )
    p.add_argument("--preset", default="quick", help=f"one of: {', '.join(PRESETS)}")
    p.add_argument(
        "--out", required=True, type=Path, default=argparse.SUPPRESS, help="output folder"
    )
    add_seed(p, help="random seed (same seed, same data)")
    p.add_argument(
        "--size",
        type=int,
        default=argparse.SUPPRESS,
        help="image side in pixels (default: the preset's, 224 for paper)",
    )
    p.add_argument(
        "--splits",
        default=argparse.SUPPRESS,
        help=f"comma-separated subset of: {', '.join(ALL_SPLITS)} (default: all)",
    )
    p.add_argument(
        "--workers", type=int, default=1, help="render in this many processes (same data)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_dataset)


def _cmd_dataset(args: argparse.Namespace) -> int:
    from sim.dataset.generate import generate

    preset = get_preset(args.preset, size=getattr(args, "size", None))
    splits = None
    text = getattr(args, "splits", None)
    if text is not None:
        splits = [s.strip() for s in str(text).split(",") if s.strip()]
        if not splits:
            raise UserError("--splits needs at least one split name")
    manifest = generate(
        args.out,
        preset,
        seed=args.seed,
        splits=splits,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        workers=args.workers,
    )
    for name, s in manifest["splits"].items():
        print(f"{name:12s} {s['trials']:6d} trials {s['frames']:8d} frames  {s['hash'][:12]}")
    print(f"dataset written to {args.out}")
    return 0
