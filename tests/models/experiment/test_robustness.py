"""The corruption benchmark: its numbers on hand-made arrays, the trial sample, the
summary, the report's table and figure, and ``grasp robustness`` end to end on a tiny
dataset with the shipped models."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.catalog import CHECKPOINT_DIR
from models.experiment.robustness import (
    condition_metrics,
    format_table,
    select_trials,
    summarize,
    summarize_results,
)

from .conftest import TinyExperiment, copy_dataset


def test_condition_metrics_known_answers() -> None:
    correct = np.array([True, True, False, False, True])
    p = np.array([0.9, 0.4, 0.85, 0.5, 0.5])
    m = condition_metrics(correct, p)
    assert m["n"] == 5
    assert m["accuracy"] == pytest.approx(0.6)
    assert m["confident_error@0.5"] == pytest.approx(0.4)
    assert m["confident_error@0.8"] == pytest.approx(0.2)
    assert m["acting@0.5"] == pytest.approx(0.4)
    assert m["acting@0.8"] == pytest.approx(0.2)
    # right 0.9, 0.4, 0.5 vs wrong 0.85, 0.5: wins 0.9>both (2), 0.5=0.5 (½) → 2.5 of 6
    assert m["auroc"] == pytest.approx(2.5 / 6)
    # bins (0.3,0.4]: one right at 0.4 → |1 − 0.4|; (0.4,0.5]: 0.5 wrong, 0.5 right → 0;
    # (0.8,0.9]: 0.85 wrong, 0.9 right → |0.5 − 0.875|
    assert m["ece"] == pytest.approx((0.6 + 0 + 2 * 0.375) / 5)
    assert m["mean_p"] == pytest.approx(0.63)
    assert condition_metrics(np.zeros(0, bool), np.zeros(0)) == {"n": 0}
    # of the three right frames one acts at θ 0.8 (0.9) and two at 0.5 (0.9, 0.5)
    assert m["acting_of_right@0.5"] == pytest.approx(2 / 3)
    assert m["gated"] == 0.0


def test_the_density_gate_keeps_frames_from_acting() -> None:
    correct = np.array([True, True, False, False, True])
    p = np.array([0.9, 0.4, 0.85, 0.5, 0.5])
    passes = np.array([True, True, False, True, False])
    m = condition_metrics(correct, p, passes=passes)
    assert m["gated"] == pytest.approx(0.4)
    assert m["confident_error@0.5"] == pytest.approx(0.2)  # 0.85 is gated, 0.5 is not
    assert m["confident_error@0.8"] == 0.0
    assert m["acting@0.5"] == pytest.approx(0.2)  # the right 0.5 is gated
    assert m["acting_of_right@0.5"] == pytest.approx(1 / 3)
    # p̂'s own numbers do not depend on the gate
    plain = condition_metrics(correct, p)
    assert (m["ece"], m["auroc"], m["mean_p"]) == (plain["ece"], plain["auroc"], plain["mean_p"])


def test_trials_are_whole_balanced_and_drawn_by_the_seed() -> None:
    # 12 trials of 3 frames; targets 0, 1, 2 in turn
    trial = np.repeat(np.arange(12), 3)
    target = trial % 3
    a = select_trials(trial, target, 6, seed=0, split="clean")
    assert select_trials(trial, target, 6, seed=0, split="clean")[0].tolist() == a[0].tolist()
    assert len(a) == 6 and all(len(r) == 3 and np.all(np.diff(r) == 1) for r in a)
    assert sorted(int(target[r[0]]) for r in a) == [0, 0, 1, 1, 2, 2]
    others = [select_trials(trial, target, 6, seed=s, split="clean") for s in range(1, 6)]
    assert any([r[0] for r in o] != [r[0] for r in a] for o in others)
    assert len(select_trials(trial, target, None, seed=0, split="clean")) == 12


def _doc() -> dict[str, Any]:
    def cell(acc: float, ce: float) -> dict[str, Any]:
        m = {
            "n": 10,
            "accuracy": acc,
            "ece": 0.1,
            "auroc": 0.8,
            "confident_error@0.5": ce,
            "confident_error@0.8": ce / 2,
            "acting@0.5": acc,
            "acting@0.8": acc / 2,
            "mean_p": 0.7,
        }
        return {"evident": m, "all": {**m, "accuracy": acc / 2}}

    per_set = {
        "none": {"0": cell(1.0, 0.0)},
        "jpeg": {"4": cell(0.8, 0.1), "5": cell(0.4, 0.3)},
    }
    return {
        "config": {"severities": [4, 5], "thetas": [0.5, 0.8], "corruptions": ["jpeg"]},
        "sample": {"Clean": {"trials": 1, "of_trials": 4, "evident_frames": 10}},
        "results": {"BMLP": {"Clean": per_set, "UfBg": json.loads(json.dumps(per_set))}},
    }


def test_summary_averages_sets_and_severities() -> None:
    s = summarize(_doc())
    rows = s["models"]["BMLP"]
    assert list(rows) == ["none", "jpeg"]
    assert rows["none"]["accuracy"] == pytest.approx(1.0)
    assert rows["jpeg"]["accuracy"] == pytest.approx(0.6)
    assert rows["jpeg"]["harsh"]["confident_error@0.5"] == pytest.approx(0.2)
    assert rows["jpeg"]["by_severity"]["5"]["accuracy"] == pytest.approx(0.4)
    assert rows["jpeg"]["n"] == 40
    assert summarize(_doc(), "all")["models"]["BMLP"]["jpeg"]["accuracy"] == pytest.approx(0.3)
    both = _doc()
    both["results"] = {"BGRU": both["results"]["BMLP"], **both["results"]}  # as sorted JSON
    assert list(summarize(both)["models"]) == ["BMLP", "BGRU"]
    text = format_table(s)
    assert "jpeg" in text and "0.600" in text
    # JSON's missing numbers (NaN written as null) are left out of the means
    doc = _doc()
    doc["results"]["BMLP"]["UfBg"]["jpeg"]["5"]["evident"]["auroc"] = None
    got = summarize_results(doc["results"], [4, 5])["models"]["BMLP"]["jpeg"]["auroc"]
    assert got == pytest.approx(0.8) and not math.isnan(got)


def test_report_table_and_figure(tmp_path: Path) -> None:
    from models.experiment.figures import plot_robustness
    from models.experiment.report import render_html

    s = summarize(_doc())
    page = render_html({"robustness": s})
    assert "Corruption benchmark" in page and "BMLP — jpeg" in page
    assert "No corruption benchmark" in render_html({})
    png = plot_robustness(tmp_path / "robustness.png", s)
    assert png.stat().st_size > 1000


def test_the_report_opens_with_the_corruption_table_beside_tables_i_ii(tmp_path: Path) -> None:
    from models.experiment.figures import plot_robustness
    from models.experiment.report import ROBUSTNESS_HEADING, render_html
    from tests.models.experiment.test_report import _passing_metrics

    s = summarize(_doc())
    png = plot_robustness(tmp_path / "robustness.png", s).read_bytes()
    page = render_html({**_passing_metrics(), "robustness": s}, {"robustness": png})
    heading = page.index(ROBUSTNESS_HEADING)
    # right after Table II, before every later section; its figure goes with it
    assert page.index("Table I —") < page.index("Table II —") < heading
    assert heading < page.index('alt="robustness"') < page.index("The paper's findings")
    assert page.index("The paper's findings") < page.index("<h2>Figures</h2>")
    assert page.count('alt="robustness"') == 1
    # the harsh severities' accuracy, confident errors and acting beside the means
    assert "acc, sev. 4–5" in page and "acting θ 0.5, sev. 4–5" in page


@pytest.mark.slow
def test_grasp_robustness_on_a_tiny_dataset(
    tmp_path: Path, tiny_experiment: TinyExperiment
) -> None:
    from grasp.cli import main

    # The tiny preset's Clean and UfBg frames (seed 0): the shared tiny experiment's
    # (conftest.py), the same frames ``generate(data, get_preset("tiny"), seed=0)`` renders.
    data = copy_dataset(tiny_experiment.dataset, tmp_path / "data")
    runs = [str(CHECKPOINT_DIR / "bmlp"), str(CHECKPOINT_DIR / "bgru")]

    def bench(out: Path, *extra: str) -> dict[str, Any]:
        argv = ["robustness", "--run", runs[0], "--run", runs[1], "--data", str(data)]
        argv += ["--out", str(out), "--trials", "1", "--severities", "1,5", "--T", "4", *extra]
        assert main([*argv, "--corruptions", "jpeg,occlusion", "--no-progress"]) == 0
        got: dict[str, Any] = json.loads((out / "robustness.json").read_text())
        return got

    doc = bench(tmp_path / "rob")
    assert set(doc["results"]) == {"BMLP", "BGRU"}
    clean = doc["results"]["BMLP"]["Clean"]
    assert set(clean) == {"none", "jpeg", "occlusion"} and set(clean["jpeg"]) == {"1", "5"}
    assert doc["sample"]["Clean"]["trials"] == 1
    assert clean["none"]["0"]["all"]["n"] == doc["sample"]["Clean"]["frames"]
    # the same command gives the same numbers (seeded sample, corruptions and masks)
    assert bench(tmp_path / "again")["results"] == doc["results"]
    # with a features cache: the same numbers, and a second run reads the cached features
    cache = tmp_path / "cache"
    assert bench(tmp_path / "cached", "--features-cache", str(cache))["results"] == doc["results"]
    files = sorted(cache.rglob("clean-jpeg-5.npy"))
    assert len(files) == 1 and len(list(cache.rglob("*.npy"))) == 2 * 5
    np.save(files[0], np.zeros_like(np.load(files[0])))
    reread = bench(tmp_path / "reread", "--features-cache", str(cache))["results"]
    assert reread["BMLP"]["Clean"]["jpeg"]["5"] != doc["results"]["BMLP"]["Clean"]["jpeg"]["5"]
    assert reread["BMLP"]["UfBg"] == doc["results"]["BMLP"]["UfBg"]
    # clear errors
    assert main(["robustness", "--run", runs[0], "--data", str(tmp_path / "none")]) == 2
    assert main(["robustness", "--run", runs[0], "--data", str(data), "--corruptions", "fog"]) == 2
    assert main(["robustness", "--run", str(tmp_path), "--data", str(data)]) == 2
