"""``grasp train``, ``grasp calibrate`` and ``grasp predict``: the recognition heads."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.cliargs import HelpFormatter, add_seed, comma_list, positive_int
from core.errors import UserError
from models.catalog import EXTRA_INPUTS, HEAD_KINDS

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger(__name__)


def _load_backbone(path: Path | None, input_size: int | None = None) -> Any:
    from models.backbone.extractor import Backbone

    return Backbone.load(path, input_size=input_size)


def _check_data(root: Path) -> None:
    if not Path(root).is_dir():
        raise UserError(
            f"dataset folder {root} does not exist; make one with "
            f"`grasp sim dataset --preset tiny --out {root}`"
        )


# ------------------------------------------------------------------------------ train
def _train(args: argparse.Namespace) -> int:
    from core.atomic import atomic_dir, prepare_output_dir
    from models.inference.checkpoint import RunConfig, save_run
    from models.inference.feature_set import concat_feature_sets, load_feature_set
    from models.inference.recognizer import BayesianRecognizer
    from models.training.train import TrainConfig, train_head

    out = prepare_output_dir(args.out, overwrite=args.overwrite)
    _check_data(args.data)
    extra = tuple(dict.fromkeys(args.extra or ()))
    backbone = _load_backbone(args.backbone, args.input_size)
    t0 = time.perf_counter()
    train_splits = comma_list(args.train_split)
    if not train_splits:
        raise UserError("--train-split names no split")
    if args.val_split in train_splits:
        raise UserError(f"--val-split {args.val_split} is also a training split")
    if args.camera_randomization and extra:
        raise UserError("--camera-randomization takes image features only, not --extra")
    parts = []
    for name in [*train_splits, args.val_split]:
        fs = load_feature_set(args.data, name, backbone=backbone, extra=extra)
        if (fs.targets < 0).any():
            raise UserError(
                f"split {name!r} has frames of undefined targets (label -1); train and "
                "validate on splits of defined targets only"
            )
        parts.append(fs)
    *trains, val = parts
    randomized: tuple[str, ...] = ()
    if args.camera_randomization:
        from models.training.corrupted import CAMERA_RANDOMIZATION, camera_randomized

        trains = [
            camera_randomized(fs, args.data, name, backbone, seed=args.seed)
            for fs, name in zip(trains, train_splits, strict=True)
        ]
        randomized = CAMERA_RANDOMIZATION
    train = trains[0] if len(trains) == 1 else concat_feature_sets(trains)
    names = train.class_names or tuple(f"target{i}" for i in range(int(train.targets.max()) + 1))
    cfg = TrainConfig(
        model=args.model,
        epochs=args.epochs,
        patience=args.patience,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
    )
    log.info(
        "training %s on %d frames / %d trials (val %d frames), %d inputs",
        args.model,
        len(train),
        len(train.trials),
        len(val),
        train.dim,
    )
    result = train_head(cfg, train, val, num_classes=len(names))
    config = RunConfig(
        head=result.head.spec,
        class_names=names,
        feature_dim=int(backbone.feature_dim),
        backbone_id=str(backbone.id),
        input_size=int(backbone.input_size),
        extra=extra,
        extra_dim=train.extra_dim,
        T=args.T,
        seed=args.seed,
        train={
            **cfg.to_dict(),
            "data": str(args.data),
            "train_split": args.train_split,
            "val_split": args.val_split,
            "camera_randomization": list(randomized),
        },
    )
    # The validation split scored the way the recognizer runs (T MC samples).
    from models.inference.checkpoint import Run

    rec = BayesianRecognizer(
        Run(dir=out, config=config, head=result.head),
        T=args.T,
        seed=args.seed,
        warn_uncalibrated=False,
    )
    ev = rec.evaluate_split(val, progress=True)
    defined = val.targets >= 0
    correct = ev.target == val.targets
    mc: dict[str, float] = {"val_accuracy": float(correct[defined].mean())}
    if val.evident is not None and (val.evident & defined).any():
        sel = val.evident & defined
        mc["val_accuracy_evident"] = float(correct[sel].mean())
    if config.head.bayesian:
        mc.update(_data_uncertainty_stats(ev.data_uncertainty, val.evident))
    metrics = {
        "best_epoch": result.best_epoch,
        "epochs_run": len(result.history),
        "best": result.best,
        "mc": {**mc, "T": rec.T, "seed": args.seed},
        "frames": {"train": len(train), "val": len(val)},
        "train_seconds": round(time.perf_counter() - t0, 1),
        "history": result.history,
    }
    with atomic_dir(out) as tmp:
        save_run(tmp, config, result.head, metrics=metrics)
    line = ", ".join(f"{k} {v:.3f}" for k, v in mc.items())
    print(f"wrote {out}: {args.model}, best epoch {result.best_epoch}, {line} (T={rec.T})")
    return 0


# Below this mean σ² on the validation frames the aleatoric head has collapsed: it no
# longer tells noisy or ambiguous frames from clean ones (docs/recognition.md).
COLLAPSED_SIGMA2 = 1e-3


def _data_uncertainty_stats(du: np.ndarray, evident: np.ndarray | None) -> dict[str, float]:
    """Mean σ² on the validation frames (all, evident, the rest); warns on a collapse."""
    import numpy as np

    out = {"val_data_uncertainty": float(np.mean(du))}
    if evident is not None and evident.any() and (~evident).any():
        out["val_data_uncertainty_evident"] = float(np.mean(du[evident]))
        out["val_data_uncertainty_other"] = float(np.mean(du[~evident]))
    if out["val_data_uncertainty"] < COLLAPSED_SIGMA2:
        log.warning(
            "the data uncertainty has collapsed (mean σ² %.2g on the validation frames): the "
            "head has fitted its training frames so closely that the aleatoric unit carries "
            "little signal; try fewer --epochs or a smaller --patience (docs/recognition.md)",
            out["val_data_uncertainty"],
        )
    return out


def _register_train(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        formatter_class=HelpFormatter,
        help="train a recognition head on cached backbone features",
        description=(
            "Train a BMLP / BGRU (Bayesian, MC dropout + aleatoric head) or MLP / GRU\n"
            "baseline on the backbone features of a dataset made by `grasp sim dataset`.\n"
            "Features are extracted once with the default backbone and cached; training\n"
            "stops early when the validation loss stops improving. RUN gets config.json,\n"
            "head.pt and metrics.json.\n\n"
            "examples:\n"
            "  grasp train --model bmlp --data data/tiny --out runs/bmlp\n"
            "  grasp train --model bgru --data data/quick --out runs/bgru --epochs 50 --seed 1\n"
            "  grasp train --model bmlp --data data/quick --out runs/bmlp-vel --extra velocity\n"
            "  grasp train --model bmlp --data data/paper --train-split grtj_train \\\n"
            "      --val-split grtj_val --out runs/bmlp-camera --camera-randomization\n"
        ),
    )
    p.add_argument("--model", choices=HEAD_KINDS, required=True, help="head kind")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--out", type=Path, required=True, help="run folder to write")
    p.add_argument("--epochs", type=positive_int, default=100, help="most epochs")
    p.add_argument("--patience", type=positive_int, default=10, help="early-stopping patience")
    p.add_argument(
        "--batch-size", type=positive_int, default=64, help="frames (or trials) per batch"
    )
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    add_seed(p, help="training and MC-mask seed")
    p.add_argument("--T", type=positive_int, default=100, help="MC-dropout samples at inference")
    p.add_argument(
        "--train-split",
        default="train",
        help="split to train on (comma-separated: several, joined)",
    )
    p.add_argument("--val-split", default="val", help="split for early stopping")
    p.add_argument(
        "--extra",
        action="append",
        choices=EXTRA_INPUTS,
        help="extra input appended to the image features (repeatable)",
    )
    p.add_argument(
        "--camera-randomization",
        action="store_true",
        help="also train on a camera-randomised copy of every training frame (one of "
        "JPEG, Gaussian noise, white balance, exposure, motion blur or low resolution "
        "per frame, severity 1-5; the benchmark's other corruptions stay unseen)",
    )
    p.add_argument("--backbone", type=Path, default=None, help="backbone checkpoint")
    p.add_argument("--input-size", type=int, default=None, help="backbone input size")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty RUN")
    p.set_defaults(func=_train)


# -------------------------------------------------------------------------- calibrate
def _calibrate(args: argparse.Namespace) -> int:
    from models.inference.calibration import fit_calibrator
    from models.inference.checkpoint import load_config, save_calibrator
    from models.inference.feature_set import load_feature_set
    from models.inference.recognizer import load_recognizer

    config = load_config(args.run)
    if not config.head.bayesian:
        raise UserError(
            f"run {args.run} is a {config.kind} baseline: its confidence is the max softmax; "
            "calibrate a bmlp or bgru run"
        )
    _check_data(args.data)
    backbone = _load_backbone(args.backbone, config.input_size)
    T = args.T or config.T
    rec = load_recognizer(args.run, backbone=backbone, T=T, seed=args.seed)
    fs = load_feature_set(args.data, args.split, backbone=backbone, extra=config.extra)
    ev = rec.evaluate_split(fs, progress=True)
    correct = ev.target == fs.targets
    u, raw = ev.uncertainties(), ev.confidence
    if args.corrupted:
        import numpy as np

        from models.training.corrupted import corrupted_features

        if config.extra:
            raise UserError(f"--corrupted: run {args.run} takes extra inputs {config.extra}")
        xc, _ = corrupted_features(args.data, args.split, backbone, seed=args.seed)
        evc = rec.evaluate_trials(xc, fs.trials, progress=True)
        u = np.concatenate([u, evc.uncertainties()])
        raw = np.concatenate([raw, evc.confidence])
        correct = np.concatenate([correct, evc.target == fs.targets])
    cal, report = fit_calibrator(
        u,
        correct,
        raw_confidence=raw,
        epochs=args.epochs,
        seed=args.seed,
        progress=True,
    )
    save_calibrator(
        args.run,
        cal,
        {
            **report.to_dict(),
            "split": args.split,
            "T": T,
            "seed": args.seed,
            "corrupted": bool(args.corrupted),
        },
    )
    print(
        f"wrote {Path(args.run) / 'calibrator.pt'}: {report.n_frames} {args.split} frames, "
        f"accuracy {report.accuracy:.3f}, ECE {report.ece_raw:.4f} (max p*) -> "
        f"{report.ece_calibrated:.4f} (calibrated)"
    )
    return 0


def _register_calibrate(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate",
        formatter_class=HelpFormatter,
        help="fit the calibration network of a trained run",
        description=(
            "Run the trained head with T MC-dropout samples over the validation split,\n"
            "label each frame 1 (prediction right) or 0 (wrong) and fit the 3-32-64-1\n"
            "calibration network from (entropy, mutual information, data uncertainty)\n"
            "with binary cross-entropy. Saves calibrator.pt in RUN.\n\n"
            "examples:\n"
            "  grasp calibrate --run runs/bmlp --data data/tiny\n"
            "  grasp calibrate --run runs/bgru --data data/quick --split val --T 50\n"
        ),
    )
    p.add_argument("--run", type=Path, required=True, help="run folder from grasp train")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--split", default="val", help="split to fit on")
    p.add_argument("--T", type=positive_int, default=None, help="MC samples (default: the run's)")
    add_seed(p, help="MC-mask and fitting seed")
    p.add_argument("--epochs", type=positive_int, default=200, help="most epochs")
    p.add_argument(
        "--corrupted",
        action="store_true",
        help="also fit on a corrupted copy of every frame of the split (one camera "
        "corruption of sim/corruptions.py per frame at a random severity 1-5)",
    )
    p.add_argument("--backbone", type=Path, default=None, help="backbone checkpoint")
    p.set_defaults(func=_calibrate)


# ---------------------------------------------------------------------------- predict
def _read_image(path: Path) -> np.ndarray:
    import numpy as np
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except FileNotFoundError:
        raise UserError(f"image {path} does not exist") from None
    except (UnidentifiedImageError, OSError) as e:
        raise UserError(f"{path} is not a readable image ({e})") from e


def _predict(args: argparse.Namespace) -> int:
    from core.frame import Frame
    from models.inference.checkpoint import load_config
    from models.inference.recognizer import load_recognizer

    config = load_config(args.run)
    rgb = _read_image(args.image)
    meta: dict[str, object] = {}
    if args.velocity is not None:
        meta["velocity"] = [float(v) for v in args.velocity.split(",")]
    elif "velocity" in config.extra:
        raise UserError(
            f"run {args.run} was trained with --extra velocity; pass --velocity VX,VY,VZ"
        )
    frames = args.frames
    if frames is None:
        frames = HELD_VIEW_FRAMES if config.head.recurrent else 1
    backbone = _load_backbone(args.backbone, config.input_size)
    rec = load_recognizer(args.run, backbone=backbone, T=args.T or config.T, seed=args.seed)
    rec.reset()
    for k in range(frames):  # the camera held on the view: the estimate after the last
        est = rec.step(Frame(rgb=rgb, t=k / HELD_VIEW_FPS, source=str(args.image), meta=meta))
    print(json.dumps({**est.to_dict(), "frames": frames}, indent=2))
    return 0


#: ``grasp predict`` on a recurrent head (BGRU, GRU): the image is a view the camera has
#: held for this many frames at HELD_VIEW_FPS, and the estimate is the one after the last.
#: One frame is the first frame of a reach, where a recurrent head has learnt that the
#: view says little: the shipped BGRU gave a median σ² of 0.20 on one-frame reaches of 11
#: evident Clean views, 0.081 after 10 frames (0.080 after 30), against 0.45 on the first
#: frame and 0.069 on the evident frames of real GrTj reaches (docs/recognition.md).
HELD_VIEW_FRAMES = 10
HELD_VIEW_FPS = 30.0


def _velocity_arg(v: str) -> str:
    parts = v.split(",")
    try:
        [float(x) for x in parts]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{v!r} is not comma-separated numbers") from e
    return v


def _register_predict(sub: Any) -> None:
    p = sub.add_parser(
        "predict",
        formatter_class=HelpFormatter,
        help="print the Estimate of one image (JSON)",
        description=(
            "Run a trained run on one image and print the Estimate:\n"
            "p*, target, entropy, mutual information, data uncertainty, calibrated\n"
            "probability and per-stage latency. Images of any size are resized to the\n"
            "backbone's input size. A recurrent head (BGRU, GRU) sees the image as a view\n"
            "the camera held for --frames frames (a one-frame reach is the start of a\n"
            "reach, where it has learnt to be unsure).\n\n"
            "examples:\n"
            "  grasp predict --run runs/bmlp --image view.png\n"
            "  grasp predict --run models/checkpoints/bgru --image view.png --frames 1\n"
            "  grasp predict --run runs/bmlp-vel --image view.png --velocity 0.1,0,-0.05\n"
        ),
    )
    p.add_argument("--run", type=Path, required=True, help="run folder from grasp train")
    p.add_argument("--image", type=Path, required=True, help="RGB image (PNG, JPEG)")
    p.add_argument("--T", type=positive_int, default=None, help="MC samples (default: the run's)")
    add_seed(p, help="MC-mask seed")
    p.add_argument("--velocity", type=_velocity_arg, default=None, help="VX,VY,VZ (m/s)")
    p.add_argument("--backbone", type=Path, default=None, help="backbone checkpoint")
    p.add_argument(
        "--frames",
        type=positive_int,
        default=None,
        help=f"the camera holds the view for N frames, the estimate is the last one's "
        f"(default: {HELD_VIEW_FRAMES} for a recurrent head, 1 otherwise; 1: a one-frame reach)",
    )
    p.set_defaults(func=_predict)


# --------------------------------------------------------------------------- evaluate
def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from models.experiment.evaluation import PROGRESS_BINS, progress_label, progress_rows
    from models.inference.checkpoint import load_config
    from models.inference.feature_set import load_feature_set
    from models.inference.recognizer import load_recognizer
    from models.metrics.classification import (
        accuracy,
        accuracy_by_progress,
        calibration_errors,
        trial_progress,
    )
    from models.metrics.gesture import GestureRule

    config = load_config(args.run)
    _check_data(args.data)
    backbone = _load_backbone(args.backbone, config.input_size)
    T = args.T or config.T
    rec = load_recognizer(args.run, backbone=backbone, T=T, seed=args.seed)
    rows: list[dict[str, Any]] = []
    for split in args.splits.split(","):
        fs = load_feature_set(args.data, split, backbone=backbone, extra=config.extra)
        ev = rec.evaluate_split(fs, progress=not args.no_progress)
        defined = fs.targets >= 0
        correct = ev.target == fs.targets
        # Bayesian runs are judged on the calibrated probability, baselines on max softmax.
        conf = ev.p_calibrated if config.head.bayesian else ev.confidence
        ece, mce = calibration_errors(conf[defined], correct[defined])
        evident = fs.evident if fs.evident is not None else np.ones(len(fs), bool)
        grtj: dict[str, Any] = {}
        if split.startswith("grtj_"):
            motion, table1 = _grtj_masks(args.data, split)
            motion, table1 = motion & defined, table1 & defined
            trial = np.zeros(len(fs), np.int64)
            for k, idx in enumerate(fs.trials):
                trial[idx] = k
            got = progress_rows(ev.target, fs.targets, trial_progress(trial), motion)
            _, counts = accuracy_by_progress(
                fs.targets, fs.targets, trial_progress(trial), table1, PROGRESS_BINS
            )
            from_t0 = {progress_label(k): int(c) for k, c in enumerate(counts)}
            grtj = {
                "accuracy_all_motion": accuracy(ev.target, fs.targets, motion),
                "frames_table1": int(table1.sum()),
                "frames_all_motion": int(motion.sum()),
                "gesture_rule": GestureRule().to_dict(),
                "accuracy_by_progress": {
                    b: {"accuracy": a, "frames": n, "frames_from_gesture": from_t0[b]}
                    for b, (a, n) in got.items()
                },
            }
        else:
            table1 = defined & evident
        rows.append(
            {
                "split": split,
                "frames": len(fs),
                "accuracy": accuracy(ev.target, fs.targets, defined),
                "accuracy_evident": accuracy(ev.target, fs.targets, defined & evident),
                # Table I's frames: evident (SyTj), or from the recognised gesture while the
                # arm moves toward the target (GrTj).
                "accuracy_table1": accuracy(ev.target, fs.targets, defined & table1),
                "ece": ece,
                "mce": mce,
                "mean_confidence": float(np.mean(conf)) if len(conf) else float("nan"),
                **grtj,
            }
        )
    result = {"run": str(args.run), "model": config.kind, "T": T, "seed": args.seed, "splits": rows}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{config.kind} run {args.run} (T={T}, seed {args.seed}); ECE/MCE with 10 bins")
        print(
            f"{'split':<14}{'frames':>8}{'acc':>8}{'acc(ev)':>9}{'acc(T.I)':>10}"
            f"{'ECE':>8}{'MCE':>8}"
        )
        for r in rows:
            print(
                f"{r['split']:<14}{r['frames']:>8}{r['accuracy']:>8.3f}"
                f"{r['accuracy_evident']:>9.3f}{r['accuracy_table1']:>10.3f}"
                f"{r['ece']:>8.3f}{r['mce']:>8.3f}"
            )
        rule = GestureRule()
        print(
            "acc(T.I): Table I's frames — evident (SyTj); GrTj: from the recognised gesture\n"
            f"(t = 0: forearm speed >= {rule.speed:g} m/s held for {rule.min_duration:g} s) "
            "while the arm moves toward the target"
        )
        for r in rows:
            if "accuracy_by_progress" in r:
                print(
                    f"\n{r['split']}: acc(T.I) {r['accuracy_table1']:.3f} on "
                    f"{r['frames_table1']} frames; all motion (from the first frame) "
                    f"{r['accuracy_all_motion']:.3f} on {r['frames_all_motion']} frames"
                )
                print("all motion by trial progress (0 = first frame, 1 = last)")
                print(f"{'progress':<10}{'frames':>8}{'from t=0':>10}{'acc':>8}")
                for b, v in r["accuracy_by_progress"].items():
                    print(
                        f"{b:<10}{v['frames']:>8}{v['frames_from_gesture']:>10}"
                        f"{v['accuracy']:>8.3f}"
                    )
    return 0


def _grtj_masks(data: Path, split: str) -> tuple[np.ndarray, np.ndarray]:
    """A GrTj split's frames while the arm moves (all motion, from the trial's first frame)
    and Table I's frames (the same from the recognised gesture on), from its labels."""
    from models.experiment.evaluation import accuracy_mask, all_motion_mask
    from sim.dataset import load_split

    labels = load_split(data, split).labels
    return all_motion_mask(labels), accuracy_mask("GrTj", labels)


def _register_evaluate(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        formatter_class=HelpFormatter,
        help="accuracy and calibration error of a trained run on dataset splits",
        description=(
            "Run a trained (and, for bmlp/bgru, calibrated) run over dataset splits and\n"
            "print frame accuracy, accuracy on evident frames, and ECE/MCE (10 equal-width\n"
            "bins) of its confidence: the calibrated probability for bmlp/bgru, the max\n"
            "softmax for the mlp/gru baselines. Undefined-target frames are left out.\n"
            "For grtj_* splits also Table I's frames (from the recognised reach gesture,\n"
            "docs/evaluation.md) beside all motion, and the accuracy by trial progress.\n\n"
            "examples:\n"
            "  grasp evaluate --run models/checkpoints/bmlp --data data/quick --splits clean\n"
            "  grasp evaluate --run runs/bgru --data data/quick --splits clean,noisy,ufbg --json\n"
        ),
    )
    p.add_argument("--run", type=Path, required=True, help="run folder from grasp train")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--splits", default="clean", help="comma-separated split names")
    p.add_argument("--T", type=positive_int, default=None, help="MC samples (default: the run's)")
    add_seed(p, help="MC-mask seed")
    p.add_argument("--backbone", type=Path, default=None, help="backbone checkpoint")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_evaluate)


def register(subparsers: Any) -> None:
    _register_train(subparsers)
    _register_calibrate(subparsers)
    _register_evaluate(subparsers)
    _register_predict(subparsers)
