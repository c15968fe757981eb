"""Replay: the same model over a lossless recording reproduces the recorded estimates
exactly; another model gives the comparison (agreement, autonomy, p̂ traces)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from grasp.cli import main
from hardware.sim_arm import grasp_angles as sim_grasp_angles
from server.recording.replay import replay
from server.recording.setup import build_recording
from server.runtime.assembly import build_console
from server.runtime.telemetry import Snapshot
from server.settings import load_config
from server.wire.protocol import ScriptedRun

REPO = Path(__file__).resolve().parents[3]
CHECKPOINTS = REPO / "models" / "checkpoints"


def record_run(folder: Path, *, model: str, targets: list[int], camera: str = "png") -> Path:
    cfg = load_config(
        None,
        {
            "viser": False,
            "port": 0,
            "model": model,
            "seed": 7,
            "recordings_dir": folder,
            "record_camera": camera,
            "checkpoints": CHECKPOINTS,
        },
    )
    console = build_console(cfg)
    rec = build_recording(console, cfg)
    seen: list[bool] = []
    done = threading.Event()

    def watch(snap: Snapshot) -> None:  # a scripted run's reaches follow without a gap
        if seen and seen[-1] and not snap.reach.active:
            done.set()
        seen.append(snap.reach.active)

    console.tick_listeners.append(watch)
    try:
        console.start()
        path = rec.start("run.mcap")
        console.control(ScriptedRun(type="scripted_run", targets=targets), source="t")
        assert done.wait(90), "the scripted run did not end"
        stats = rec.stop()
    finally:
        console.stop()
    assert stats is not None and stats.dropped == 0 and stats.tick_gaps == 0
    return path


@pytest.mark.slow
def test_same_model_replay_reproduces_the_recorded_estimates_exactly(tmp_path: Path) -> None:
    path = record_run(tmp_path, model="bgru", targets=[2, 0])
    r = replay(path, CHECKPOINTS / "bgru")
    assert r["seed"] == 7 and r["camera_format"] == "png"
    assert r["compared"] >= 10  # ticks of two reaches: fewer when the loop ran slow
    # trial 0 before the first reach, then one trial of dropout masks per reach
    assert {row["trial"] for row in r["rows"]} == {0, 1, 2}
    # The two reaches were recorded from their first frame: bit for bit (probs, p̂,
    # target). Trial 0 began before the recording did; its first frames are not in it.
    whole = [row for row in r["rows"] if row["from_trial_start"]]
    assert {row["trial"] for row in whole} == {1, 2}
    assert r["reproducible"] == len(whole) >= 10
    assert r["reproducible_identical"] == r["reproducible"]
    assert all(row["same"] for row in whole)
    assert r["agreement"] > 0.9

    # Another model over the same frames: the comparison, printed and written.
    out = tmp_path / "cmp"
    code = main(["replay", str(path), "--run", str(CHECKPOINTS / "bmlp"), "--out", str(out)])
    assert code == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["recorded_model"] == "bgru" and report["replay_model"] == "bmlp"
    assert report["compared"] == r["compared"] and 0.0 <= report["agreement"] <= 1.0
    assert report["identical"] < report["compared"]  # a different model differs
    assert "replay_acted" in report and "console_acted" in report
    lines = out.with_suffix(".csv").read_text().splitlines()
    assert len(lines) == r["frames"] + 1 and lines[0].startswith("t,frame_id,trial")


@pytest.mark.slow
def test_calibrator_replay_rescores_the_recorded_estimates(tmp_path: Path) -> None:
    """--calibrator keeps each recorded prediction and its uncertainties and gives it the
    p̂ of another calibration network: the recording's own calibrator gives back the
    recorded p̂ exactly, a changed one other p̂ with the same targets."""
    import shutil

    import torch

    from core.errors import UserError
    from models.inference.checkpoint import load_run, save_calibrator

    path = record_run(tmp_path, model="bgru", targets=[1], camera="jpeg")
    same = replay(path, None, calibrator=CHECKPOINTS / "bgru")
    # How many ticks a reach lasts depends on how fast the loop ran (about 30 at 30 Hz; 20
    # on a loaded machine): a few are enough to compare.
    assert same["replay_model"] == "bgru-calibrator" and same["compared"] >= 5
    assert same["compared"] == same["frames"]  # frames without an estimate are left out
    assert same["identical"] == same["compared"] and same["max_abs_dp"] == 0.0

    changed = tmp_path / "bgru-recalibrated"
    shutil.copytree(CHECKPOINTS / "bgru", changed)
    run = load_run(changed, require_calibrator=True)
    assert run.calibrator is not None
    with torch.no_grad():
        run.calibrator.fc3.bias -= 3.0  # far less confident
    save_calibrator(changed, run.calibrator)
    out = tmp_path / "recal"
    args = ["replay", str(path), "--calibrator", str(changed), "--out", str(out)]
    assert main([*args, "--threshold", "0.9"]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["agreement"] == 1.0  # the predictions are the recorded ones
    assert report["identical"] == 0 and report["max_abs_dp"] > 0.05
    rows = out.with_suffix(".csv").read_text().splitlines()
    assert len(rows) == same["frames"] + 1
    assert report["replay_settings"]["threshold"] == 0.9
    assert len(report["replay_acted"]) <= len(report["recorded_acted"])

    with pytest.raises(UserError, match="fitted on the uncertainties of a bmlp head"):
        replay(path, None, calibrator=CHECKPOINTS / "bmlp")
    assert main(["replay", str(path), "--calibrator", str(changed), "--run", str(changed)]) == 2
    with pytest.raises(UserError, match="--calibrator"):
        replay(path, None, calibrator=tmp_path / "nowhere")


@pytest.mark.slow
def test_replay_through_the_recorded_model_acts_when_the_console_did(tmp_path: Path) -> None:
    """The recording's own model at its own settings (θ, dwell, hysteresis and the grasp
    angles of its targets) turns the wrist at the times, and to the classes, the console
    did: autonomy was not "never" for want of grasp angles."""
    path = record_run(tmp_path, model="bmlp", targets=[2, 0])
    r = replay(path, CHECKPOINTS / "bmlp")
    assert r["grasp_angles"] == {str(k): a for k, a in sim_grasp_angles().items()}
    # "rotating to 90° for the box": the object the console turned the wrist to
    console = [(round(a["t"], 6), a["target"]) for a in r["console_acted"]]
    assert all(" for the " in a["reason"] for a in r["console_acted"])
    assert console, "the console never acted on this run"
    for trace in ("recorded_acted", "replay_acted"):
        assert [(round(a["t"], 6), a["target"]) for a in r[trace]] == console, trace
