"""``grasp calibrate --corrupted`` and ``grasp density`` end to end on a tiny rendered
dataset with the shipped backbone."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest


@pytest.mark.slow
def test_corrupted_calibration_and_density_gate_on_a_tiny_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from PIL import Image

    from grasp.cli import main
    from models.training.corrupted import corrupted_features
    from sim.dataset import generate, load_split
    from sim.presets import get_preset

    data, run = tmp_path / "data", tmp_path / "run"
    generate(data, get_preset("tiny"), seed=0, splits=["train", "val"], progress=False)
    n_val = len(load_split(data, "val").frames)
    argv = ["train", "--model", "bmlp", "--data", str(data), "--out", str(run)]
    assert main([*argv, "--epochs", "2", "--T", "5", "--input-size", "64"]) == 0
    cal = ["calibrate", "--run", str(run), "--data", str(data), "--epochs", "5", "--T", "5"]
    assert main([*cal, "--corrupted"]) == 0
    report = json.loads((run / "metrics.json").read_text())["calibration"]
    assert report["corrupted"] is True and report["n_frames"] == 2 * n_val
    # the corrupted copy is cached, seeded and differs from the clean features
    from models.backbone.extractor import Backbone

    bb = Backbone.load(input_size=64)
    xc, draw = corrupted_features(data, "val", bb, seed=0, progress=False)
    assert sorted(p.name for p in (data / "features" / bb.id).glob("val.corrupted-*")) == [
        "val.corrupted-seed0.json",
        "val.corrupted-seed0.npy",
    ]
    again, draw2 = corrupted_features(data, "val", bb, seed=0, progress=False)
    assert np.array_equal(again, xc) and np.array_equal(draw.corruption, draw2.corruption)
    assert ((draw.severity >= 1) & (draw.severity <= 5)).all()

    # Camera randomisation of the training frames: a second, corrupted copy of every
    # training frame, drawn from the camera pool only and in its own seed space.
    from models.training.corrupted import CAMERA_RANDOMIZATION, draw_corruptions
    from sim.corruptions import CORRUPTIONS

    rand = tmp_path / "run-camera"
    argv_r = ["train", "--model", "bmlp", "--data", str(data), "--out", str(rand)]
    assert main([*argv_r, "--epochs", "2", "--T", "5", "--input-size", "64"]) == 0
    n_train = len(load_split(data, "train").frames)
    config = json.loads((rand / "config.json").read_text())
    assert config["train"]["camera_randomization"] == []
    assert (
        main(
            [
                *argv_r,
                "--epochs",
                "2",
                "--T",
                "5",
                "--input-size",
                "64",
                "--overwrite",
                "--camera-randomization",
            ]
        )
        == 0
    )
    config = json.loads((rand / "config.json").read_text())
    assert config["train"]["camera_randomization"] == list(CAMERA_RANDOMIZATION)
    assert json.loads((rand / "metrics.json").read_text())["frames"]["train"] == 2 * n_train
    assert (data / "features" / bb.id / "train.camera-seed0.npy").is_file()
    ids = np.arange(400)
    pool = {CORRUPTIONS.index(c) for c in CAMERA_RANDOMIZATION}
    camera = draw_corruptions(
        ids, seed=0, split="train", names=CAMERA_RANDOMIZATION, space="randomization"
    )
    assert set(camera.corruption.tolist()) == pool  # every one drawn, no other
    calib = draw_corruptions(ids, seed=0, split="train", names=CAMERA_RANDOMIZATION)
    assert not np.array_equal(camera.severity, calib.severity)  # another seed space
    assert main([*argv_r, "--overwrite", "--camera-randomization", "--extra", "velocity"]) == 2
    assert main([*argv_r, "--overwrite", "--train-split", "train,val", "--val-split", "val"]) == 2

    dens = ["density", "--run", str(run), "--data", str(data), "--train-split", "train"]
    dens += ["--val-split", "val", "--every", "2", "--T", "5", "--no-progress"]
    assert main(dens) == 0
    assert "wrote" in capsys.readouterr().out
    gate = json.loads((run / "metrics.json").read_text())["density"]
    assert gate["val_pass_evident_right"] >= 0.95 and gate["threshold"] > 0
    assert (run / "density.npz").is_file()
    img = tmp_path / "view.png"
    Image.fromarray(np.full((32, 32, 3), 128, np.uint8)).save(img)
    assert main(["predict", "--run", str(run), "--image", str(img), "--T", "5"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert math.isfinite(est["feature_distance"]) and isinstance(est["in_distribution"], bool)
    # clear errors
    assert main([*dens, "--keep", "1.5"]) == 2
    assert main(["density", "--run", str(run), "--data", str(tmp_path / "none")]) == 2
