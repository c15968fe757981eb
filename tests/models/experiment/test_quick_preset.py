"""The real recognizer stack still learns: ImageNet features of the shipped backbone, the
Bayesian heads, the calibration network, every test set and the report.

The tiny preset with a random backbone (test_pipeline.py) checks the pipeline's plumbing;
these check learning with the shipped backbone, at two sizes:

* ``make test``: the tiny preset's frames (the shared tiny experiment's, conftest.py) with
  the shipped backbone on ONNX Runtime, about a minute on 2 cores. Measured for seed 0:
  Clean accuracy BMLP 0.79, MLP 0.77, BGRU 0.69, GRU 0.69; Clean BMLP ECE 0.11; the
  random backbone on the same frames gives 0.29 (every model).
* ``make test-long``: the quick preset as a user runs it, ``grasp experiment --preset quick
  --seed 0 --workers 2`` (about 2 minutes on 2 cores; measured for seed 0: Clean BMLP
  0.82, ECE 0.05).

The floors are far below what each gives, so they catch a broken stack, not a seed's
noise or another CPU's rounding.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from models.catalog import DEFAULT_CHECKPOINT

from .conftest import TinyExperiment, copy_dataset


@pytest.mark.slow
def test_tiny_preset_with_the_shipped_backbone(
    tmp_path: Path, tiny_experiment: TinyExperiment
) -> None:
    from grasp.cli import main

    if not Path(DEFAULT_CHECKPOINT).is_file():
        pytest.fail(f"the shipped backbone {DEFAULT_CHECKPOINT} is missing")
    out = tmp_path / "tiny-shipped"
    data = copy_dataset(tiny_experiment.dataset, tmp_path / "dataset")
    argv = ["experiment", "--preset", "tiny", "--runtime", "onnx", "--out", str(out)]
    assert main([*argv, "--dataset", str(data), "--no-progress"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    acc, cal = doc["accuracy"], doc["calibration"]
    assert doc["run"]["settings"]["backbone_runtime"] == "onnx", doc["run"]
    random = tiny_experiment.metrics["accuracy"]["Clean"]["BMLP"]
    for model in ("BMLP", "BGRU", "MLP", "GRU"):
        assert acc["Clean"][model] > 0.5, (model, acc["Clean"])  # chance: 0.25
        assert acc["Noisy"][model] > 0.4, (model, acc["Noisy"])
    assert acc["Clean"]["BMLP"] > random + 0.1, (acc["Clean"], random)
    assert cal["Clean"]["BMLP"]["ece"] < 0.2
    unc = doc["uncertainty_by_group"]["BMLP"]["data_uncertainty"]
    assert unc["Ambiguous"]["median"] > unc["Evident"]["median"]
    # GrTj: near chance from the resting posture, better on the final approach
    prog = list(doc["accuracy_by_progress"]["GrTj"]["accuracy"]["BMLP"].values())
    assert sum(prog[-3:]) / 3 > prog[0] + 0.2, prog
    assert len(doc["claims"]) == 4 and all(c["evidence"] for c in doc["claims"])
    assert "Table I" in (out / "report.html").read_text()


@pytest.mark.slow
@pytest.mark.long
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
