"""``grasp adapt``: whole recordings kept apart, the head fine-tuned on the frames of the
fitting recordings, the calibrator refitted on held-out reaches, the feature-density gate
fitted on the frames fine-tuned on, a model card with before/after measures on recordings
it never trained on."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from core.frame import Frame
from grasp.cli import main
from hardware.base import ArmState, ServoCommand
from models.inference.checkpoint import load_run
from models.inference.feature_set import FeatureSet
from models.inference.recognizer import load_recognizer
from models.training.adapt import AdaptConfig, adapted_gate, split_reaches, split_recordings
from models.training.density_fit import fit_gate
from server.recording.writer import McapWriter
from server.runtime.telemetry import Snapshot
from server.wire.protocol import NO_REACH, Reach
from tests.server._fakes import FakeTick

REPO = Path(__file__).resolve().parents[3]
BMLP = REPO / "models" / "checkpoints" / "bmlp"
CLASSES = ("bottle", "box", "mug", "ball")
#: A "camera" the shipped model never saw: each class is one flat colour.
COLOURS = ((200, 30, 30), (30, 200, 30), (30, 30, 200), (200, 200, 30))


def _features(trial_sizes: list[int]) -> FeatureSet:
    n = sum(trial_sizes)
    starts = np.cumsum([0, *trial_sizes])
    return FeatureSet(
        feats=np.arange(n, dtype=np.float32)[:, None].repeat(3, axis=1),
        targets=np.zeros(n, np.int64),
        trials=[np.arange(a, b) for a, b in itertools.pairwise(starts)],
        evident=np.zeros(n, bool),
    )


def test_recordings_are_kept_apart() -> None:
    names = ["a", "b", "c", "d"]
    fit, ev = split_recordings(names, AdaptConfig(eval_recordings=("b",)))
    assert (fit, ev) == (["a", "c", "d"], ["b"])
    fit, ev = split_recordings(names, AdaptConfig(eval_fraction=0.5, seed=3))
    assert len(ev) == 2 and sorted(fit + ev) == names and not set(fit) & set(ev)
    with pytest.raises(UserError, match="at least two recordings"):
        split_recordings(["a"], AdaptConfig())
    with pytest.raises(UserError, match="not a recording"):
        split_recordings(names, AdaptConfig(eval_recordings=("z",)))
    fit, ev = split_recordings(names, AdaptConfig(eval_recordings=("b",), fit_recordings=("d",)))
    assert (fit, ev) == (["d"], ["b"])
    with pytest.raises(UserError, match="at once"):
        split_recordings(names, AdaptConfig(eval_recordings=("b",), fit_recordings=("b",)))
    with pytest.raises(UserError, match="leave one to fit"):
        split_recordings(["a", "b"], AdaptConfig(eval_recordings=("a", "b")))


def test_reaches_are_held_out_whole() -> None:
    a, b = _features([5, 6, 7, 8]), _features([3, 4, 5])
    train, held = split_reaches([a, b], 0.3, seed=0)
    assert len(train.trials) + len(held.trials) == 7 and len(held.trials) == 2
    assert len(train) + len(held) == len(a) + len(b)
    # every trial on one side, whole: its frames are the consecutive rows of one trial
    for fs in (train, held):
        for t in fs.trials:
            rows = fs.feats[t, 0]
            assert np.array_equal(np.diff(rows), np.ones(len(rows) - 1))
    with pytest.raises(UserError, match="one reach each"):
        split_reaches([_features([5]), _features([4])], 0.3, seed=0)


def _clusters(trial_sizes: list[int], seed: int) -> FeatureSet:
    """Trials of 16-d features round one mean per class (targets 0, 1, 2, 3 in turn); the
    second half of each trial evident."""
    rng = np.random.default_rng(seed)
    means = 4.0 * np.eye(4, 16)
    starts = np.cumsum([0, *trial_sizes])
    targets = np.concatenate([np.full(n, i % 4) for i, n in enumerate(trial_sizes)])
    evident = np.concatenate([np.arange(n) >= n // 2 for n in trial_sizes])
    return FeatureSet(
        feats=(means[targets] + rng.normal(0, 1, (len(targets), 16))).astype(np.float32),
        targets=targets.astype(np.int64),
        trials=[np.arange(a, b) for a, b in itertools.pairwise(starts)],
        evident=evident,
    )


def test_the_adapted_gate_is_grasp_densitys_fit_on_the_frames_fine_tuned_on() -> None:
    train, held = _clusters([10] * 12, seed=0), _clusters([10] * 4, seed=1)
    predicted = held.targets.copy()
    predicted[::3] = (predicted[::3] + 1) % 4  # a third of the held-out frames wrong
    dens, gate = adapted_gate(train, held, predicted, 4, keep=0.9)
    assert dens is not None and dens.threshold is not None
    # the same fit and threshold as grasp density's on these frames
    ok = predicted == held.targets
    same, report = fit_gate(train.feats, train.targets, 4, held.feats, ok, held.evident, keep=0.9)
    assert dens.threshold == pytest.approx(same.threshold, rel=1e-6)
    assert gate["threshold"] == pytest.approx(report.threshold, rel=1e-6)
    assert gate["train_frames"] == 120 and gate["val_frames"] == int((ok & held.evident).sum())
    assert gate["val_pass_evident_right"] >= 0.9
    _, passes = dens.gate(held.feats)
    assert gate["heldout_frames"] == 40 and gate["heldout_blocked"] == int((~passes).sum())
    # far from every class mean: blocked
    assert not dens.gate(np.full((1, 16), 40.0, np.float32))[1][0]
    # no evident held-out frame right: no gate, and why
    dens, gate = adapted_gate(train, held, (held.targets + 1) % 4, 4, keep=0.9)
    assert dens is None and "no evident validation frame" in gate["error"]
    with pytest.raises(UserError, match="--gate-keep"):
        AdaptConfig(gate_keep=0.0)


def _recording(path: Path, seed: int) -> Path:
    """Four reaches of 12 frames, one per class, each class a noisy flat colour."""
    rng = np.random.default_rng(seed)
    w = McapWriter(path, camera_format="png", metadata={"class_names": json.dumps(CLASSES)})
    w.start()
    i = 0
    for k in rng.permutation(4):
        for step in range(14):
            t = 100.0 + i / 30.0
            rgb = np.clip(
                np.array(COLOURS[k], np.float64) + rng.normal(0, 12, (64, 64, 3)), 0, 255
            ).astype(np.uint8)
            reach = (
                Reach(
                    active=True,
                    target=int(k),
                    target_name=CLASSES[k],
                    run_position=None,
                    run_length=None,
                )
                if step < 12
                else NO_REACH
            )
            tick = FakeTick(
                index=i,
                t=t,
                frame=Frame(rgb=rgb, t=t, source="test", index=i),
                estimate=None,
                command=ServoCommand(0.0, False),
                arm=ArmState(wrist_deg=0.0, wrist_cmd_deg=0.0, gripper_closed=False, t=t),
            )
            w.tick(
                Snapshot(tick=tick, class_names=CLASSES, threshold=0.5, mode="shared", reach=reach)
            )
            i += 1
    w.close()
    return path


@pytest.mark.slow
def test_adapt_fine_tunes_recalibrates_and_writes_a_model_card(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recs = [str(_recording(tmp_path / f"lab-{j}.mcap", seed=j)) for j in range(3)]
    data = tmp_path / "lab"
    assert main(["dataset", "from-recordings", *recs, "--out", str(data), "--no-progress"]) == 0
    out = tmp_path / "bmlp-lab"
    args = ["adapt", "--from", str(data), "--run", str(BMLP), "--out", str(out)]
    args += ["--eval", "lab-2", "--T", "10", "--epochs", "20", "--lr", "1e-3", "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "evaluated on lab-2 (48 frames)" in printed

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fit_recordings"] == ["lab-0", "lab-1"]
    assert metrics["eval_recordings"] == ["lab-2"]
    assert metrics["frames"]["eval"] == 48
    assert metrics["frames"]["train"] + metrics["frames"]["heldout"] == 96
    assert metrics["best_epoch"] >= 1  # the flat colours are learnt
    before, after = metrics["before"], metrics["after"]
    assert after["accuracy"] > before["accuracy"] and after["accuracy"] > 0.9
    for m in (before, after):
        assert {"ece", "confident_error_rate@0.5", "acting_rate@0.5"} <= set(m)
    assert metrics["calibration"]["split"] == "held-out reaches"

    card = (out / "MODEL_CARD.md").read_text()
    assert "| accuracy (every labelled frame) |" in card
    assert f"{100 * after['accuracy']:.1f} %" in card
    assert "| confident errors: wrong with p̂ ≥ 0.5 |" in card
    assert "--eval lab-2" in card and "lab-0, lab-1" in card

    # the feature-density gate, fitted on the frames fine-tuned on, placed on the held-out
    # reaches; reported in the card and in metrics.json where grasp density puts it
    assert (out / "density.npz").is_file()
    gate = metrics["density"]
    assert gate["train_frames"] == metrics["frames"]["train"]
    assert gate["heldout_frames"] == metrics["frames"]["heldout"]
    assert 0 <= gate["heldout_blocked"] <= gate["heldout_frames"]
    assert gate["threshold"] > 0 and gate["val_pass_evident_right"] >= 0.95
    assert "## Density gate" in card and f"≤ {gate['threshold']:.3f}" in card
    assert f"It blocks {gate['heldout_blocked']} of the {gate['heldout_frames']} held-out" in card
    assert "| held back by the density gate |" in card
    assert "density gate: threshold" in printed
    for key in ("gated", "confident_error_rate_gated@0.5", "acting_rate_gated@0.5"):
        assert key in after and key in before  # the shipped BMLP has its own gate
    assert after["confident_error_rate_gated@0.5"] <= after["confident_error_rate@0.5"]

    # a run folder like grasp train + calibrate writes: loadable, calibrated, same kind
    run = load_run(out, require_calibrator=True)
    base = load_run(BMLP)
    assert run.config.kind == "bmlp" and run.config.class_names == base.config.class_names
    assert run.config.train["adapted_from"] == str(BMLP)
    rec = load_recognizer(out, load_backbone=False)
    assert rec.model_name == "bmlp"
    assert rec.density is not None and rec.density.threshold == pytest.approx(gate["threshold"])
    # the console's path: the recognizer with its backbone gates a camera frame
    from models.backbone.extractor import Backbone

    bb = Backbone.load(input_size=run.config.input_size)
    live = load_recognizer(out, backbone=bb, T=10)
    live.reset()
    rgb = np.clip(np.array(COLOURS[0], np.float64) + np.zeros((64, 64, 3)), 0, 255)
    est = live.step(Frame(rgb=rgb.astype(np.uint8), t=0.0, source="test", index=0))
    assert math.isfinite(est.feature_distance)
    assert est.in_distribution == (est.feature_distance <= gate["threshold"])


def test_adapt_refuses_a_dataset_that_is_not_of_recordings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "manifest.json").write_text(json.dumps({"splits": {"train": {}}}))
    base = ["adapt", "--run", str(BMLP), "--out", str(tmp_path / "o")]
    assert main([*base, "--from", str(tmp_path / "d")]) == 2
    assert "not a dataset of recordings" in capsys.readouterr().err
    assert main([*base, "--from", str(tmp_path / "none")]) == 2
    assert "grasp dataset from-recordings" in capsys.readouterr().err
    assert main([*base, "--from", str(tmp_path / "d"), "--heldout", "1.5"]) == 2
    assert not (tmp_path / "o").exists()
