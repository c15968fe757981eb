"""The quick preset end to end with the shipped backbone, as a user runs it:
``grasp experiment --preset quick --seed 0 --workers 2`` (about 2 minutes on 2 cores).

The tiny preset (tests/models/experiment/test_pipeline.py) checks the pipeline's plumbing with a
random backbone; this one checks that the real recognizer stack still learns: ImageNet
features, the Bayesian heads, the calibration network, every test set and the report.
The floors are far below what the preset gives (measured for seed 0: Clean BMLP 0.82,
ECE 0.05), so they catch a broken stack, not a seed's noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from models.catalog import DEFAULT_CHECKPOINT


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_quick_preset_with_the_shipped_backbone(tmp_path: Path) -> None:
    from grasp.cli import main

    if not Path(DEFAULT_CHECKPOINT).is_file():
        pytest.fail(f"the shipped backbone {DEFAULT_CHECKPOINT} is missing")
    out = tmp_path / "quick"
    argv = ["experiment", "--preset", "quick", "--out", str(out), "--seed", "0"]
    assert main([*argv, "--workers", "2", "--no-progress"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    acc, cal = doc["accuracy"], doc["calibration"]
    assert set(acc) == {"Clean", "Noisy", "UfBg", "GrTj", "InSf"}
    for model in ("BMLP", "BGRU", "MLP", "GRU"):
        assert acc["Clean"][model] > 0.65, (model, acc["Clean"])  # chance: 0.25
        assert acc["Noisy"][model] > 0.45, (model, acc["Noisy"])
    # the calibration network fits: calibrated BMLP far better calibrated than chance-level
    assert cal["Clean"]["BMLP"]["ece"] < 0.12
    assert cal["GrTj"]["BMLP"]["ece"] < 0.12
    # data uncertainty carries signal (it once sat at 0 on every frame)
    unc = doc["uncertainty_by_group"]["BMLP"]["data_uncertainty"]
    assert unc["Ambiguous"]["median"] > unc["Evident"]["median"]
    # GrTj: chance from the resting posture, right on the final approach
    prog = doc["accuracy_by_progress"]["GrTj"]["accuracy"]["BMLP"]
    assert prog["0.0-0.1"] < 0.45 and prog["0.7-0.8"] > 0.8, prog
    assert len(doc["claims"]) == 4 and all(c["evidence"] for c in doc["claims"])
    assert "Table I" in (out / "report.html").read_text()
    seconds = doc["run"]["seconds"]
    assert all(seconds[s] > 0 for s in ("dataset", "features", "models"))
