"""A micro simulated study: real loop, simulated arm (tiny renders), a real Bayesian
recognizer over a tiny head, the real wrist control unit and study store."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from core.errors import UserError
from core.frame import Frame
from models.inference.calibration import Calibrator
from models.inference.checkpoint import RunConfig, save_calibrator, save_run
from models.inference.estimate import Estimate
from models.inference.heads import HeadSpec, build_head
from models.inference.recognizer import load_recognizer
from server.study.simulate import SimConfig, Simulation, resolve_recognizer, simulate_study

D = 12
NAMES = ("bottle", "box", "mug", "ball")


class TinyBackbone:
    """Per-channel means of a 2×2 grid as 12 features (deterministic, instant)."""

    id = "tiny-backbone"
    input_size = 16
    feature_dim = D

    def features(self, rgb_batch: np.ndarray) -> np.ndarray:
        rgb = rgb_batch[None] if rgb_batch.ndim == 3 else rgb_batch
        n, h, w, _ = rgb.shape
        g = rgb[:, : h // 2 * 2, : w // 2 * 2].reshape(n, 2, h // 2, 2, w // 2, 3)
        return (g.mean(axis=(2, 4)).reshape(n, D) / 255.0).astype(np.float32)

    def timed_features(self, rgb: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        return self.features(rgb), {"preprocess": 0.0, "backbone": 0.0}


def tiny_run(tmp: Path) -> Path:
    spec = HeadSpec("bmlp", in_dim=D, num_classes=4, hidden=8)
    cfg = RunConfig(
        head=spec, class_names=NAMES, feature_dim=D, backbone_id="tiny-backbone", input_size=16
    )
    torch.manual_seed(0)
    head = build_head(spec)
    save_run(tmp, cfg, head)
    save_calibrator(tmp, Calibrator())
    return tmp


@pytest.mark.slow
def test_micro_simulated_study_writes_table(tmp_path: Path) -> None:
    rec = load_recognizer(tiny_run(tmp_path / "run"), backbone=TinyBackbone(), T=4)
    cfg = SimConfig(participants=2, max_sessions=4, image_size=16, rate_hz=10.0, mc_samples=4)
    cfg.threshold = 0.0  # an untrained head: let it act on every estimate (shared mode)
    out = tmp_path / "out"
    summary = simulate_study(cfg, rec, out, run="tiny", progress=False)
    for name in ("table.md", "results.csv", "results.json", "config.json", "study.db"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["participant"], r["mode"]) for r in rows] == [
        ("S01", "shared"),
        ("S01", "manual"),
        ("S02", "shared"),
        ("S02", "manual"),
    ]
    # 4 sessions: participant 0 does shared first (4 shared), participant 1 manual first
    assert rows[0]["n_sessions"] == "4" and rows[1]["n_sessions"] == "0"
    assert rows[3]["n_sessions"] == "4" and rows[2]["n_sessions"] == "0"
    times = [s["duration_s"] for s in summary["sessions"]]
    assert len(times) == 8 and len(set(times)) == 8  # they come out of the simulation
    assert all(8.0 < t < 60.0 for t in times)
    for s in summary["sessions"]:
        ends = [a["t_end"] for a in s["actions"]]
        assert ends == sorted(ends) and len(ends) == 6
    data = json.loads((out / "results.json").read_text())
    assert data["config"]["participants"] == 2
    assert "| S01 |" in (out / "table.md").read_text()
    with pytest.raises(UserError, match="already holds"):
        simulate_study(cfg, rec, out, progress=False)


def test_without_a_recognizer_it_refuses(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no shipped bmlp recognizer"):
        resolve_recognizer(None, tmp_path, "bmlp", 10, None)
    with pytest.raises(UserError, match="not a trained run"):
        resolve_recognizer(tmp_path, tmp_path, "bmlp", 10, None)


def test_params_json_round_trip_and_unknown_keys() -> None:
    cfg = SimConfig(participants=3)
    cfg.participant.reaction_s = 0.4
    again = SimConfig.from_json(json.loads(json.dumps(cfg.to_json())))
    assert again == cfg
    with pytest.raises(UserError, match="unknown"):
        SimConfig.from_json({"participant": {"reaction": 1}})


class OracleRecognizer:
    """Test stand-in: names the object the simulated arm is reaching for, with
    calibrated probability ``p`` (it reads the simulation, so it is only a test tool)."""

    def __init__(self, p: float) -> None:
        self.p = p
        self.sim: Any = None
        self.target = 3

    @property
    def class_names(self) -> tuple[str, ...]:
        return NAMES

    @property
    def model_name(self) -> str:
        return "oracle"

    def reset(self) -> None:
        self.target = 3

    def step(self, frame: Frame) -> Estimate:
        arm = self.sim.arm
        slot = arm.reach_target_slot  # None once the reach is over: keep the last one
        if slot is not None:
            self.target = int(arm.config.permutation[slot])
        target = self.target
        probs = [0.02] * 4
        probs[target] = 0.94
        return Estimate(
            probs=tuple(probs),
            target=target,
            target_name=NAMES[target],
            entropy=0.3,
            mutual_info=0.01,
            data_uncertainty=0.01,
            p_calibrated=self.p,
            model="oracle",
            frame_index=frame.index,
        )


def _mode_means(p: float, tmp: Path) -> tuple[float, float, float | None]:
    cfg = SimConfig(participants=2, max_sessions=2, image_size=16, rate_hz=10.0)
    cfg.participant.speed_sd = 0.0  # same speed for both participants
    rec = OracleRecognizer(p)
    tmp.mkdir()
    sim = Simulation(cfg, rec, tmp)  # type: ignore[arg-type]
    rec.sim = sim
    try:
        sim.run()
        logs = sim.logs
    finally:
        sim.close()
    shared = [s["duration_s"] for s in logs if s["mode"] == "shared"]
    manual = [s["duration_s"] for s in logs if s["mode"] == "manual"]
    acts = [a for s in logs if s["mode"] == "shared" for a in s["actions"]]
    needed = [a for a in acts if a["needed_rotation"]]
    frac = sum(a["autonomous"] for a in needed) / len(needed) if needed else None
    return float(np.mean(shared)), float(np.mean(manual)), frac


@pytest.mark.slow
def test_participant_model_rewards_a_confident_correct_assist(tmp_path: Path) -> None:
    """Sanity of the simulated participant: with a right and confident recognizer the
    unit does the rotations and shared control is faster; with one that never clears θ
    the participant waits for it and then takes over, and shared control is slower."""
    shared, manual, frac = _mode_means(0.95, tmp_path / "good")
    assert frac == 1.0
    assert shared < manual - 1.0
    shared, manual, frac = _mode_means(0.2, tmp_path / "unsure")
    assert frac == 0.0
    assert shared > manual
