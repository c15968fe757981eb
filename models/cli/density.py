"""``grasp density``: fit a run's feature-density gate (``density.npz``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from core.cliargs import HelpFormatter, add_seed, comma_list, positive_int
from core.errors import UserError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "density",
        help="fit the feature-density gate of a run: autonomy does not act on frames "
        "unlike the training images",
        formatter_class=HelpFormatter,
        description=(
            "Fit a class-conditional Gaussian (tied, Ledoit-Wolf-shrunk covariance) on the\n"
            "backbone features of every N-th frame of the training split, and place its\n"
            "threshold on the clean validation split so that --keep of the evident frames\n"
            "the head gets right pass. Writes density.npz into RUN; the recognizer then\n"
            "reports each frame's feature distance, and autonomy does not act on a frame\n"
            "beyond the threshold (the reason says: density gate).\n\n"
            "examples:\n"
            "  grasp density --run models/checkpoints/bmlp --data data/paper\n"
            "  grasp density --run runs/bmlp --data data/quick --train-split train "
            "--val-split val --every 4\n"
        ),
    )
    p.add_argument("--run", type=Path, required=True, help="run folder of a trained head")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--train-split", default=None, help="default: the run's training split")
    p.add_argument("--val-split", default=None, help="default: the run's validation split")
    p.add_argument("--every", type=positive_int, default=16, help="use every N-th training frame")
    p.add_argument(
        "--keep",
        type=float,
        default=0.95,
        help="share of the evident, rightly recognised validation frames that must pass",
    )
    p.add_argument(
        "--norm-share",
        type=float,
        default=0.0,
        help="also a floor on the feature norm, costing this share of the 1 - keep frames "
        "the gate may block (0: the distance alone)",
    )
    p.add_argument("--T", type=positive_int, default=None, help="MC samples (default: the run's)")
    add_seed(p, help="MC-mask seed of the validation pass")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from core.atomic import write_json_atomic
    from models.backbone.extractor import Backbone
    from models.inference.checkpoint import METRICS_FILE, load_config
    from models.inference.density import save_density
    from models.inference.feature_set import load_feature_set
    from models.inference.recognizer import load_recognizer
    from models.training.density_fit import fit_gate, subsampled_features

    if not 0.0 < args.keep <= 1.0:
        raise UserError(f"--keep must lie in (0, 1]; got {args.keep}")
    if not 0.0 <= args.norm_share < 1.0:
        raise UserError(f"--norm-share must lie in [0, 1); got {args.norm_share}")
    if not Path(args.data).is_dir():
        raise UserError(f"dataset folder {args.data} does not exist")
    config = load_config(args.run)
    if config.extra:
        raise UserError(f"run {args.run} takes extra inputs; the gate sees image features only")
    train_split = args.train_split or config.train.get("train_split") or "train"
    val_split = args.val_split or config.train.get("val_split") or "val"
    backbone = Backbone.load(input_size=config.input_size)
    progress = not args.no_progress
    # a run trained on several splits (grasp train --train-split a,b): the gate sees them all
    got = [
        subsampled_features(args.data, name, backbone, every=args.every, progress=progress)
        for name in comma_list(train_split)
    ]
    x = np.concatenate([g[0] for g in got])
    t = np.concatenate([g[1] for g in got])
    rec = load_recognizer(args.run, backbone=backbone, T=args.T or config.T, seed=args.seed)
    fs = load_feature_set(args.data, val_split, backbone=backbone, progress=progress)
    ev = rec.evaluate_split(fs, progress=progress)
    dens, report = fit_gate(
        x,
        t,
        config.head.num_classes,
        fs.feats,
        ev.target == fs.targets,
        np.ones(len(fs.targets), bool) if fs.evident is None else fs.evident,
        keep=args.keep,
        norm_share=args.norm_share,
    )
    path = save_density(args.run, dens)
    metrics_path = Path(args.run) / METRICS_FILE
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
    metrics["density"] = {
        **report.to_dict(),
        "train_split": train_split,
        "every": args.every,
        "norm_share": args.norm_share,
        "val_split": val_split,
        "shrinkage": dens.info.get("shrinkage"),
    }
    write_json_atomic(metrics_path, metrics)
    print(
        f"wrote {path}: fitted on {report.train_frames} {train_split} frames; threshold "
        f"{report.threshold:.3f} passes {report.val_pass_evident_right:.3f} of the evident "
        f"right {val_split} frames and {report.val_pass_all:.3f} of all"
    )
    return 0
