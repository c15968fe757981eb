"""``grasp adapt``: whole recordings kept apart, the head fine-tuned on the frames of the
fitting recordings, the calibrator refitted on held-out reaches, a model card with
before/after measures on recordings it never trained on."""

from __future__ import annotations

import itertools
import json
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
from models.training.adapt import AdaptConfig, split_reaches, split_recordings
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

    # a run folder like grasp train + calibrate writes: loadable, calibrated, same kind
    run = load_run(out, require_calibrator=True)
    base = load_run(BMLP)
    assert run.config.kind == "bmlp" and run.config.class_names == base.config.class_names
    assert run.config.train["adapted_from"] == str(BMLP)
    assert load_recognizer(out, load_backbone=False).model_name == "bmlp"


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
