"""``grasp adapt``: teach a trained run a new camera and scene from labelled recordings."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path
from typing import Any

from core.cliargs import Commands, HelpFormatter, add_seed, positive_int
from core.errors import UserError

#: Where ``grasp dataset from-recordings`` says a dataset comes from (its manifest).
RECORDINGS_SOURCE = "recordings"


def _recording_splits(data: Path) -> list[str]:
    from sim.dataset import read_manifest

    if not Path(data).is_dir():
        raise UserError(
            f"no dataset in {data}; make one with "
            f"`grasp dataset from-recordings FILE... --out {data}`"
        )
    manifest = read_manifest(data)
    if manifest.get("source") != RECORDINGS_SOURCE:
        raise UserError(
            f"{data} is not a dataset of recordings (grasp dataset from-recordings): its "
            "splits cannot be kept apart by recording"
        )
    return list(manifest.get("splits") or {})


def _command(args: argparse.Namespace) -> str:
    """The command line that made the run (for its model card)."""
    parts = ["grasp", "adapt", "--from", str(args.data), "--run", str(args.run)]
    parts += ["--out", str(args.out)]
    for name in args.eval or ():
        parts += ["--eval", name]
    for name in args.fit or ():
        parts += ["--fit", name]
    defaults = {
        "eval_fraction": 0.5,
        "heldout": 0.3,
        "epochs": 30,
        "patience": 5,
        "lr": 1e-3,
        "gate_keep": 0.95,
    }
    for key, default in defaults.items():
        if getattr(args, key) != default and not (key == "eval_fraction" and args.eval):
            parts += [f"--{key.replace('_', '-')}", f"{getattr(args, key):g}"]
    unset: tuple[tuple[str, object], ...] = (("T", None), ("seed", 0))
    for flag, value in unset:  # the options of positive_int and add_seed
        if getattr(args, flag) != value:
            parts += [f"--{flag}", str(getattr(args, flag))]
    return " ".join(shlex.quote(p) for p in parts)


def _adapt(args: argparse.Namespace) -> int:
    from core.atomic import atomic_dir, prepare_output_dir
    from models.backbone.extractor import Backbone
    from models.inference.checkpoint import load_run, save_calibrator, save_run
    from models.inference.density import save_density
    from models.inference.feature_set import load_feature_set
    from models.training.adapt import AdaptConfig, adapt, model_card

    out = prepare_output_dir(args.out, overwrite=args.overwrite)
    if not Path(args.run).is_dir():
        raise UserError(f"no trained model in {args.run}; pass a run folder of grasp train")
    names = _recording_splits(args.data)
    run = load_run(Path(args.run), require_calibrator=True)
    cfg = AdaptConfig(
        epochs=args.epochs,
        patience=args.patience,
        lr=args.lr,
        heldout_fraction=args.heldout,
        eval_fraction=args.eval_fraction,
        eval_recordings=tuple(args.eval or ()),
        fit_recordings=tuple(args.fit or ()),
        gate_keep=args.gate_keep,
        T=args.T,
        seed=args.seed,
    )
    backbone = Backbone.load(args.backbone, input_size=run.config.input_size)
    want = run.config.backbone_id
    if want is not None and backbone.id != want:
        raise UserError(
            f"{args.run} was trained on features of backbone {want}, this backbone is "
            f"{backbone.id}; pass the run's backbone with --backbone"
        )
    recordings = {
        n: load_feature_set(args.data, n, backbone=backbone, progress=not args.no_progress)
        for n in names
    }
    names_of = next((fs.class_names for fs in recordings.values() if fs.class_names), ())
    if names_of and tuple(names_of) != tuple(run.config.class_names):
        raise UserError(
            f"the recordings' classes {list(names_of)} are not the run's "
            f"{list(run.config.class_names)}"
        )
    result = adapt(run, recordings, cfg, out_dir=out, progress=not args.no_progress)
    command = _command(args)
    metrics = {
        "adapted_from": str(args.run),
        "data": str(args.data),
        "before": result.before,
        "after": result.after,
        "fit_recordings": result.fit_recordings,
        "eval_recordings": result.eval_recordings,
        "frames": result.frames,
        "best_epoch": result.best_epoch,
        "history": result.history,
    }
    if result.density is not None:
        metrics["density"] = result.gate  # where grasp density reports its gate
    else:
        metrics["density_error"] = result.gate.get("error")
    with atomic_dir(out) as tmp:
        save_run(tmp, result.config, result.head, metrics=metrics)
        save_calibrator(tmp, result.calibrator, result.calibration)
        if result.density is not None:
            save_density(tmp, result.density)
        (tmp / "MODEL_CARD.md").write_text(
            model_card(result, base=Path(args.run), data=Path(args.data), command=command)
        )
    b, a = result.before, result.after
    print(
        f"wrote {out}: {run.config.kind} adapted on {', '.join(result.fit_recordings)}; "
        f"evaluated on {', '.join(result.eval_recordings)} ({b['frames']} frames)"
    )
    print(f"{'':<34}{'before':>8}{'after':>8}")
    for label, key in (
        ("accuracy", "accuracy"),
        ("accuracy (second half of reaches)", "accuracy_late"),
        ("ECE", "ece"),
        ("confident errors (p̂ ≥ 0.5)", "confident_error_rate@0.5"),
        ("acting rate (p̂ ≥ 0.5)", "acting_rate@0.5"),
        ("held back by the density gate", "gated"),
        ("confident errors, with the gate", "confident_error_rate_gated@0.5"),
        ("acting rate, with the gate", "acting_rate_gated@0.5"),
    ):
        if key in a:
            before = f"{b[key]:>8.3f}" if key in b else f"{'–':>8}"
            print(f"{label:<34}{before}{a[key]:>8.3f}")
    g = result.gate
    if result.density is not None:
        print(
            f"density gate: threshold {g['threshold']:.3f}, fitted on {g['train_frames']} "
            f"frames; blocks {g['heldout_blocked']} of {g['heldout_frames']} held-out frames"
        )
    else:
        print(f"no density gate: {g.get('error')}")
    if args.json:
        print(json.dumps({"before": b, "after": a}, indent=2))
    return 0


def register(sub: Commands) -> None:
    p: Any = sub.add_parser(
        "adapt",
        formatter_class=HelpFormatter,
        help="fine-tune a run's head and calibrator on labelled recordings",
        description=(
            "Teach a trained run a new camera and scene: fine-tune its head on the backbone\n"
            "features of recorded frames (the backbone stays frozen), refit its calibration\n"
            "network on held-out reaches, and measure it before and after on recordings it\n"
            "did not train on. The dataset comes from `grasp dataset from-recordings`; whole\n"
            "recordings are kept apart: --eval names the evaluation recordings (split names\n"
            "in its manifest.json), otherwise a seeded --eval-fraction of them is kept.\n"
            "It also fits the feature-density gate (as grasp density does) on the frames it\n"
            "fine-tuned on, placed on the held-out reaches, so autonomy does not act on\n"
            "frames unlike them. RUN gets config.json, head.pt, calibrator.pt, density.npz,\n"
            "metrics.json and MODEL_CARD.md (before/after accuracy, ECE and confident-error\n"
            "rate, with and without the gate; the gate's threshold).\n\n"
            "examples:\n"
            "  grasp dataset from-recordings data/recordings/lab-*.mcap --out data/lab\n"
            "  grasp adapt --from data/lab --run models/checkpoints/bmlp --out runs/bmlp-lab\n"
            "  grasp adapt --from data/lab --run models/checkpoints/bmlp --out runs/bmlp-lab \\\n"
            "      --eval run-20261219T101500Z --epochs 50\n"
        ),
    )
    p.add_argument("--from", dest="data", type=Path, required=True, help="dataset of recordings")
    p.add_argument("--run", type=Path, required=True, help="run folder to adapt")
    p.add_argument("--out", type=Path, required=True, help="run folder to write")
    p.add_argument(
        "--eval",
        action="append",
        metavar="RECORDING",
        help="a recording (split name) to evaluate on, never trained on (repeatable)",
    )
    p.add_argument(
        "--fit",
        action="append",
        metavar="RECORDING",
        help="fit only on this recording (repeatable; default: every one not evaluated on)",
    )
    p.add_argument(
        "--eval-fraction",
        type=float,
        default=0.5,
        help="share of the recordings kept for evaluation when --eval is not given",
    )
    p.add_argument(
        "--heldout",
        type=float,
        default=0.3,
        help="share of the fitting recordings' reaches held out for early stopping and "
        "the calibrator",
    )
    p.add_argument("--epochs", type=positive_int, default=30, help="most fine-tuning epochs")
    p.add_argument("--patience", type=positive_int, default=5, help="early-stopping patience")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    p.add_argument(
        "--gate-keep",
        type=float,
        default=0.95,
        help="share of the evident held-out frames the adapted head gets right that the "
        "density gate must let through",
    )
    p.add_argument("--T", type=positive_int, default=None, help="MC samples (default: the run's)")
    add_seed(p, help="splits, fine-tuning and MC-mask seed")
    p.add_argument("--backbone", type=Path, default=None, help="backbone checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--json", action="store_true", help="also print the measures as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_adapt)
