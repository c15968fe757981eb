import copy
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.experiment.figures import plot_sr_npc
from models.experiment.report import (
    check_claims,
    decision_summary,
    group_summary,
    jsonable,
    render_html,
    write_report,
)
from models.metrics.decision import bin_by_npc, sweep_thresholds


def _decision(best_sr: float, low: float) -> dict[str, Any]:
    return {"best_sr": best_sr, "best_sr_npc_lt2": low}


def _passing_metrics() -> dict[str, Any]:
    sets = ["Clean", "Noisy", "UfBg", "GrTj", "InSf"]
    ece = {"BMLP": 0.03, "BGRU": 0.05, "MLP": 0.15, "GRU": 0.35}
    med = {"Evident": 0.9, "Noisy": 0.6, "UfBg": 0.55, "UdTg": 0.5, "Ambiguous": 0.3}
    return {
        "run": {"preset": "tiny", "seed": 0, "n_bins": 10},
        "accuracy": {
            "Clean": {"BMLP": 0.73, "BGRU": 0.72, "MLP": 0.74, "GRU": 0.71},
            "Noisy": {"BMLP": 0.49, "BGRU": 0.63, "MLP": 0.49, "GRU": 0.59},
        },
        "calibration": {ds: {m: {"ece": v, "mce": 2 * v} for m, v in ece.items()} for ds in sets},
        "decision": {
            ds: {
                "BMLP": _decision(0.95, 0.93),
                "BGRU": _decision(0.96, 0.90),
                "MLP": _decision(0.97, 0.40),
                "GRU": _decision(0.94, float("nan")),  # never gets NPC < 2
            }
            for ds in ["Clean", "Noisy"]
        },
        "confidence_by_group": {
            m: {g: {"median": v, "n": 10} for g, v in med.items()} for m in ("BMLP", "BGRU")
        },
    }


def _by_name(claims: list, word: str):  # type: ignore[no-untyped-def]
    return next(c for c in claims if word in c.name)


def test_all_claims_pass_on_paper_like_numbers() -> None:
    claims = check_claims(_passing_metrics())
    assert len(claims) == 4
    assert all(c.passed for c in claims), [c for c in claims if not c.passed]
    assert "0.0300" in _by_name(claims, "ECE").evidence


def test_ece_claim_fails_when_one_set_violates() -> None:
    m = _passing_metrics()
    m["calibration"]["Noisy"]["BMLP"]["ece"] = 0.10
    m["calibration"]["Noisy"]["MLP"]["ece"] = 0.09  # as in the paper's own Table II
    c = _by_name(check_claims(m), "ECE")
    assert not c.passed
    assert "BMLP 0.1000 ≥ MLP 0.0900" in c.evidence


def test_decision_claim_fails_when_a_baseline_also_reaches_high_sr() -> None:
    m = _passing_metrics()
    m["decision"]["Noisy"]["MLP"]["best_sr_npc_lt2"] = 0.90  # ≥ 0.9 × 0.97
    assert not _by_name(check_claims(m), "SR").passed
    m = _passing_metrics()
    m["decision"]["Clean"]["BGRU"]["best_sr_npc_lt2"] = 0.5
    assert not _by_name(check_claims(m), "SR").passed


def test_order_claim_fails_when_ambiguous_beats_a_middle_group() -> None:
    m = _passing_metrics()
    m["confidence_by_group"]["BGRU"]["Ambiguous"]["median"] = 0.52
    c = _by_name(check_claims(m), "Median")
    assert not c.passed and "BGRU" in c.evidence


def test_bgru_noisy_claim() -> None:
    m = _passing_metrics()
    m["accuracy"]["Noisy"]["BGRU"] = 0.40
    assert not _by_name(check_claims(m), "BGRU").passed


def test_missing_blocks_fail_and_say_so() -> None:
    claims = check_claims({})
    assert not any(c.passed for c in claims)
    assert all(("not checked" in c.evidence) or ("no per-group" in c.evidence) for c in claims)


def test_decision_summary_from_a_sweep() -> None:
    sw = sweep_thresholds(
        ["a", "a", "b"],
        [0.0, 90.0, 45.0],
        [0.4, 0.9, 0.7],
        [90.0, 90.0, 45.0],
        thetas=[0.0, 0.5, 0.8, 1.0],
    )
    d = decision_summary(sw)
    # θ=0: a changes twice then ends right, b right -> SR 1, NPC 1.5
    # θ=0.5: a one change right, b right -> SR 1, NPC 1 (best with fewest changes)
    assert d["best_sr"] == 1.0 and d["best_sr_npc"] == 1.0 and d["best_sr_theta"] == 0.5
    assert d["best_sr_npc_lt2"] == 1.0
    assert d["min_npc_with_action"] == 0.5
    assert len(d["binned"]["edges"]) == 61


def test_group_summary_and_jsonable() -> None:
    g = group_summary([0.1, 0.2, 0.3, float("nan")])
    assert g["n"] == 3 and g["median"] == pytest.approx(0.2)
    assert group_summary([])["median"] is None
    out = jsonable({"a": np.float32(1.5), "b": [np.nan, np.int64(2)], "c": np.array([True])})
    assert json.dumps(out) == '{"a": 1.5, "b": [null, 2], "c": [true]}'


def test_html_is_self_contained_and_highlights(tmp_path: Path) -> None:
    m = _passing_metrics()
    m["posthoc"] = {"temperature": copy.deepcopy(m["calibration"])}
    m["extra_sensing"] = {"GrTj": {"BMLP": {"image": 0.82, "image+velocity": 0.86}}}
    curve = bin_by_npc(np.linspace(0, 5, 50), np.linspace(0.2, 0.9, 50))
    fig = plot_sr_npc(tmp_path / "fig8.png", {"Clean": {"BMLP": curve}})
    metrics_path, report_path = write_report(tmp_path / "out", m, {"fig8": fig})
    text = report_path.read_text()
    assert "data:image/png;base64," in text
    # nothing is fetched from anywhere: no external src/href, no script, no link tag
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", text)
    assert "<script" not in text and "<link" not in text
    assert text.count("PASS") == 4
    # Table I: best in row Noisy is BGRU 63.00, second GRU 59.00
    assert '<td class="best">63.00</td>' in text and '<td class="second">59.00</td>' in text
    assert "Temperature scaling" in text and "86.00" in text
    doc = json.loads(metrics_path.read_text())
    assert doc["schema_version"] == 1
    assert doc["figures"] == {"fig8": "fig8.png"}
    assert [c["passed"] for c in doc["claims"]] == [True] * 4
    # NaN became null, so the file is strict JSON
    assert doc["decision"]["Clean"]["GRU"]["best_sr_npc_lt2"] is None


def test_render_html_escapes_text() -> None:
    m = _passing_metrics()
    m["run"]["command"] = "<script>alert(1)</script>"
    assert "<script>alert" not in render_html(m)


def test_metrics_read_back_from_json_keep_the_table_order(tmp_path: Path) -> None:
    """metrics.json is written with sorted keys; a report made from it still lists the
    sets in the paper's order (Clean, Noisy, UfBg, GrTj, InSf) in tables and evidence."""
    write_report(tmp_path, _passing_metrics())
    again = json.loads((tmp_path / "metrics.json").read_text())
    assert list(again["calibration"]) == sorted(again["calibration"])  # alphabetical on disk
    out = tmp_path / "again"
    out.mkdir()
    write_report(out, again)
    doc = json.loads((out / "metrics.json").read_text())
    ece_evidence = doc["claims"][0]["evidence"]
    order = [ece_evidence.index(f"{ds}:") for ds in ("Clean", "Noisy", "UfBg", "GrTj", "InSf")]
    assert order == sorted(order)
    html_text = (out / "report.html").read_text()
    table2 = html_text[html_text.index("Table II") :]
    cols = [table2.index(f"<th>{ds}</th>") for ds in ("Clean", "Noisy", "UfBg", "GrTj", "InSf")]
    assert cols == sorted(cols)


def test_table_one_shows_grtj_from_the_gesture_and_the_all_motion_row_under_it() -> None:
    m = _passing_metrics()
    m["accuracy"]["GrTj"] = {"BMLP": 0.70, "BGRU": 0.69}
    m["accuracy"]["InSf"] = {"BMLP": 0.60, "BGRU": 0.61}
    old = render_html(m)  # metrics written before t = 0 was the recognised gesture
    assert "GrTj, all motion" not in old and "first frame (metrics written before t = 0" in old
    m["grtj_gesture"] = {
        "rule": {"speed_m_s": 0.02, "min_duration_s": 0.1},
        "accuracy_all_motion": {"BMLP": 0.6234, "BGRU": 0.6111},
    }
    text = render_html(m)
    assert "forearm speed ≥ 0.02 m/s held for 0.1 s" in text
    table1 = text[text.index("Table I") : text.index("Table II")]
    rows = [table1.index(f'<td class="label">{r}</td>') for r in ("GrTj", "GrTj, all motion")]
    assert rows[0] < rows[1] < table1.index('<td class="label">InSf</td>')
    assert "62.34" in table1 and "61.11" in table1
