"""Where two runs part: the first stage whose digests differ, then the numbers."""

import copy
import json
from pathlib import Path

import pytest

from grasp.cli import main
from models.experiment.reproducibility import compare_runs, file_digest


def _doc() -> dict:
    return {
        "schema_version": 1,
        "run": {
            "seed": 0,
            "seconds": {"total": 12.0},
            "digests": {
                "frames": {"clean": "aa", "train": "bb"},
                "features": {"clean": "11", "train": "22"},
            },
        },
        "accuracy": {"Clean": {"BMLP": 0.8, "MLP": 0.7}, "UfBg": {"BMLP": 0.6}},
        "calibration": {"Clean": {"BMLP": {"ece": 0.05, "bins": [0.1, 0.2]}}},
        "claims": [{"name": "ECE", "passed": False}, {"name": "Noisy", "passed": True}],
    }


def test_identical_runs_part_nowhere() -> None:
    c = compare_runs(_doc(), _doc())
    assert c["parted_at"] is None and c["numbers_differing"] == 0
    assert c["numbers"] == 6  # seconds and digests are not results
    assert c["verdicts_equal"] and c["digests_known"]


def test_the_first_differing_stage_is_named() -> None:
    b = copy.deepcopy(_doc())
    b["run"]["seconds"]["total"] = 99.0  # timings never count
    b["run"]["digests"]["features"]["train"] = "23"
    b["accuracy"]["UfBg"]["BMLP"] = 0.65
    b["accuracy"]["Clean"]["MLP"] = 0.69
    c = compare_runs(_doc(), b)
    assert c["parted_at"] == "features"
    assert c["differing_splits"] == {"frames": [], "features": ["train"]}
    assert c["numbers_differing"] == 2
    assert c["max_accuracy_gap"] == pytest.approx(0.05)
    assert c["max_accuracy_gap_at"] == "accuracy.UfBg.BMLP"
    b["run"]["digests"]["frames"]["clean"] = "ab"
    assert compare_runs(_doc(), b)["parted_at"] == "frames"


def test_verdicts_and_old_runs_without_digests() -> None:
    b = copy.deepcopy(_doc())
    del b["run"]["digests"]
    b["claims"][0]["passed"] = True
    c = compare_runs(_doc(), b)
    assert not c["digests_known"] and not c["verdicts_equal"]
    assert c["parted_at"] is None  # the numbers are the same; only a verdict record differs


def test_grasp_compare_reads_folders_and_files(tmp_path: Path, capsys) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metrics.json").write_text(json.dumps(_doc()))
    b = _doc()
    b["accuracy"]["Clean"]["BMLP"] = 0.75
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "1 of 6 differ" in out and "5.0 points" in out and "parted at: numbers" in out
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nope")]) == 2
    assert "no metrics.json" in capsys.readouterr().err


def test_file_digest_changes_with_content(tmp_path: Path) -> None:
    p = tmp_path / "f.npy"
    p.write_bytes(b"abc")
    d = file_digest(p)
    assert len(d) == 16 and d == file_digest(p)
    p.write_bytes(b"abd")
    assert file_digest(p) != d
