"""Merging seeds: mean ± sd of the table numbers, claims on the means, margins per claim."""

import copy
import json

import pytest

from core.errors import UserError
from models.experiment.report import check_claims, claim_margins
from models.experiment.seeds import mean_and_sd, parse_seeds, seed_claims, summarize_seeds
from tests.models.experiment.test_report import _passing_metrics


def _seed(shift: float):
    m = copy.deepcopy(_passing_metrics())
    m["accuracy"]["Noisy"]["BGRU"] += shift
    m["calibration"]["Clean"]["BMLP"]["ece"] += shift / 10
    m["calibration"]["Clean"]["BMLP"]["reliability"] = {"bins": [1, 2, 3]}
    return m


def test_mean_and_sd_keep_the_tree_and_skip_per_run_tables() -> None:
    mean, sd = mean_and_sd([_seed(0.0), _seed(0.02), _seed(0.04)])
    assert mean["accuracy"]["Noisy"]["BGRU"] == pytest.approx(0.65)
    assert sd["accuracy"]["Noisy"]["BGRU"] == pytest.approx(0.02)
    assert sd["accuracy"]["Clean"]["BMLP"] == pytest.approx(0.0)
    assert "reliability" not in mean["calibration"]["Clean"]["BMLP"]
    # A number that is NaN in every seed (no threshold with NPC < 2) stays NaN.
    assert (
        mean["decision"]["Clean"]["GRU"]["best_sr_npc_lt2"]
        != mean["decision"]["Clean"]["GRU"]["best_sr_npc_lt2"]
    )


def test_margins_are_positive_exactly_when_the_claims_hold() -> None:
    good = _passing_metrics()
    for c, (_, margin) in zip(check_claims(good), claim_margins(good), strict=True):
        assert c.passed and margin > 0, c.name
    bad = copy.deepcopy(good)
    bad["accuracy"]["Noisy"]["BGRU"] = 0.40  # below BMLP's 0.49
    bad["calibration"]["UfBg"]["BGRU"]["ece"] = 0.5  # above both baselines
    margins = dict(zip([c.name for c in check_claims(bad)], claim_margins(bad), strict=True))
    assert margins[next(n for n in margins if "BGRU is more" in n)][1] == pytest.approx(-0.09)
    assert margins[next(n for n in margins if "ECE" in n)][1] == pytest.approx(0.15 - 0.5)


def test_claims_decided_on_the_means_and_counted_per_seed() -> None:
    # BGRU beats BMLP on Noisy by 0.14 in two seeds and loses by 0.06 in the third.
    runs = [_seed(0.0), _seed(0.0), _seed(-0.20)]
    claims = {c["name"]: c for c in seed_claims(runs)}
    noisy = next(c for n, c in claims.items() if "BGRU is more" in n)
    assert noisy["passed"] and noisy["seeds_held"] == 2 and noisy["seeds"] == 3
    assert noisy["margin_mean"] == pytest.approx((0.14 + 0.14 - 0.06) / 3)
    assert noisy["margin_sd"] > 0.1


def test_summary_files(tmp_path) -> None:
    summary = summarize_seeds(tmp_path, {0: _seed(0.0), 1: _seed(0.02)})
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["seeds"] == [0, 1] and doc["kind"] == "seed-summary"
    assert len(doc["claims"]) == 4 == len(summary["claims"])
    html = (tmp_path / "report.html").read_text()
    # Tables first, the run's settings last.
    assert html.index("Table I") < html.index("findings") < html.index("Run settings")
    assert "±" in html and "seed-1/report.html" in html


def test_the_seed_summary_opens_with_the_corruption_table_beside_tables_i_ii(tmp_path) -> None:
    from models.experiment.report import ROBUSTNESS_HEADING
    from models.experiment.robustness import summarize
    from tests.models.experiment.test_robustness import _doc

    per_seed = {}
    for seed, shift in ((0, 0.0), (1, 0.16)):
        doc = _doc()
        doc["results"]["BMLP"]["Clean"]["jpeg"]["5"]["evident"]["accuracy"] += shift
        per_seed[seed] = {**_seed(0.0), "robustness": summarize(doc)}
    summary = summarize_seeds(tmp_path, per_seed)
    rob = summary["mean"]["robustness"]
    # jpeg accuracy over the sets and severities 4, 5: seed 0 (0.8 + 0.4 + 0.8 + 0.4) / 4 =
    # 0.60, seed 1 (0.8 + 0.56 + 0.8 + 0.4) / 4 = 0.64; over the seeds 0.62 ± 0.028
    assert rob["models"]["BMLP"]["jpeg"]["accuracy"] == pytest.approx(0.62)
    assert rob["severities"] == [4, 5]
    html = (tmp_path / "report.html").read_text()
    heading = html.index(ROBUSTNESS_HEADING)
    assert html.index("Table II —") < heading < html.index("findings")
    assert "BMLP — jpeg" in html and "severities 4, 5" in html
    assert "0.620 ± 0.028" in html


@pytest.mark.parametrize("text", ["", "a", "0,-1", "1,1"])
def test_bad_seed_lists(text: str) -> None:
    with pytest.raises(UserError, match="--seeds"):
        parse_seeds(text)


def test_seed_list() -> None:
    assert parse_seeds("0, 1,2") == [0, 1, 2]


def test_grtj_all_motion_accuracy_is_averaged_and_shown_with_its_sd(tmp_path) -> None:
    runs = []
    for acc in (0.60, 0.64):
        m = _seed(0.0)
        m["accuracy"]["GrTj"] = {"BMLP": acc + 0.05}
        m["grtj_gesture"] = {
            "rule": {"speed_m_s": 0.02, "min_duration_s": 0.1},
            "accuracy_all_motion": {"BMLP": acc},
        }
        runs.append(m)
    mean, sd = mean_and_sd(runs)
    assert sd["grtj_gesture"]["accuracy_all_motion"]["BMLP"] == pytest.approx(0.0283, rel=1e-2)
    assert mean["grtj_gesture"]["accuracy_all_motion"]["BMLP"] == pytest.approx(0.62)
    assert mean["grtj_gesture"]["rule"] == {"speed_m_s": 0.02, "min_duration_s": 0.1}
    summarize_seeds(tmp_path, dict(enumerate(runs)))
    html = (tmp_path / "report.html").read_text()
    assert "62.00 ± 2.83" in html and "GrTj, all motion" in html
