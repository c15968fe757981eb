from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.experiment.evaluation import (
    FrameResults,
    accuracy_mask,
    all_motion_mask,
    compute_metrics,
    frame_groups,
    make_figures,
)
from models.experiment.report import check_claims, write_report

from .conftest import TINY_ARGV, TinyExperiment

ORIENT = [0.0, 90.0, 45.0, -45.0]


def _labels(
    rng: np.random.Generator,
    n_trials: int,
    length: int,
    grtj: bool = False,
    undefined: bool = False,
) -> dict[str, Any]:
    trial = np.repeat(np.arange(n_trials), length)
    step = np.tile(np.arange(length), n_trials)
    target = np.repeat(rng.integers(0, 4, n_trials), length)
    if undefined:
        target[:] = -1
    evident = step >= length // 2
    if grtj:
        segment = np.where(step < length // 2, "R", np.where(step < length - 3, "E", "H"))
    else:
        segment = np.where(evident, "E", np.where(step < length // 4, "A", "B"))
    # at rest for two frames, then moving well above the gesture threshold until the hold:
    # at 30 fps the gesture is recognised on step 5 (steps 2-5 span 0.1 s)
    speed = np.where((step >= 2) & (segment != "H"), 0.3, 0.0)
    return {
        "trial": trial,
        "step": step,
        "target": target,
        "evident": evident,
        "segment": segment,
        "distance": np.tile(np.linspace(0.8, 0.1, length), n_trials),
        "speed": speed,
        "time": (step / 30.0).astype(np.float32),
    }


def _results(rng: np.random.Generator, lab: dict[str, Any], skill: float) -> FrameResults:
    n = len(lab["target"])
    right = rng.uniform(size=n) < np.where(lab["evident"], skill, 0.3)
    tgt = np.where(lab["target"] >= 0, lab["target"], 0)
    pred = np.where(right, tgt, (tgt + rng.integers(1, 4, n)) % 4)
    conf = np.clip(np.where(right, 0.8, 0.35) + rng.normal(0, 0.1, n), 0, 1)
    return FrameResults(
        pred=pred,
        confidence=conf,
        entropy=1 - conf,
        mutual_info=0.1 * (1 - conf),
        data_uncertainty=rng.uniform(size=n),
        alternatives={"raw": np.clip(conf + 0.1, 0, 1)},
    )


def _fixture() -> tuple[dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(0)
    labels = {
        "Clean": _labels(rng, 6, 20),
        "Noisy": _labels(rng, 6, 20),
        "UfBg": _labels(rng, 6, 20),
        "UdTg": _labels(rng, 6, 20, undefined=True),
        "GrTj": _labels(rng, 6, 20, grtj=True),
    }
    labels["InSf"] = labels["Clean"]
    results = {
        ds: {
            m: _results(rng, labels[ds], 0.9 if m.startswith("B") else 0.7)
            for m in ("BMLP", "BGRU", "MLP", "GRU")
        }
        for ds in labels
    }
    return results, labels


def test_masks_and_groups() -> None:
    _, labels = _fixture()
    assert accuracy_mask("Clean", labels["Clean"]).sum() == 60
    # GrTj, all motion: everything but the 3 halted frames per trial; Table I: from the
    # recognised gesture (step 5) on
    assert all_motion_mask(labels["GrTj"]).sum() == 6 * 17
    mask = accuracy_mask("GrTj", labels["GrTj"])
    assert mask.sum() == 6 * 12
    assert np.array_equal(mask, all_motion_mask(labels["GrTj"]) & (labels["GrTj"]["step"] >= 5))
    groups = frame_groups(labels)
    assert list(groups) == ["Evident", "Noisy", "UfBg", "UdTg", "Ambiguous"]
    ds, mask = groups["Ambiguous"]
    assert ds == "Clean" and mask.sum() == 60


def test_compute_metrics_blocks() -> None:
    results, labels = _fixture()
    extra = {"BMLP": results["GrTj"]["BMLP"]}
    m = compute_metrics(results, labels, ORIENT, extra_sensing=extra, run={"preset": "unit"})
    assert set(m["accuracy"]) == {"Clean", "Noisy", "UfBg", "GrTj", "InSf"}  # not UdTg
    acc = m["accuracy"]["Clean"]["BMLP"]
    fr, lab = results["Clean"]["BMLP"], labels["Clean"]
    assert acc == pytest.approx(np.mean((fr.pred == lab["target"])[lab["evident"]]))
    cal = m["calibration"]["Noisy"]["GRU"]
    assert cal["n"] == 120 and 0 <= cal["ece"] <= cal["mce"] + 1e-12
    assert set(m["posthoc"]["raw"]) == set(m["calibration"])
    assert set(m["decision"]) == {"Clean", "Noisy", "UfBg", "GrTj"}
    d = m["decision"]["Clean"]["BMLP"]
    assert len(d["sweep"]["thetas"]) == 501 and d["sweep"]["n_trials"] == 6
    assert m["confidence_by_group"]["BGRU"]["UdTg"]["n"] == 60
    assert set(m["uncertainty_by_group"]["BMLP"]) == {"entropy", "mutual_info", "data_uncertainty"}
    assert (
        m["extra_sensing"]["GrTj"]["BMLP"]["image"]
        == m["extra_sensing"]["GrTj"]["BMLP"]["image+velocity"]
    )
    assert len(check_claims(m)) == 4
    prog = m["accuracy_by_progress"]["GrTj"]
    assert sum(prog["frames"].values()) == all_motion_mask(labels["GrTj"]).sum()
    assert sum(prog["frames_from_gesture"].values()) == accuracy_mask("GrTj", labels["GrTj"]).sum()
    assert prog["frames_from_gesture"]["0.0-0.1"] == 0  # steps 0-1, before t = 0
    assert set(prog["accuracy"]) == set(results["GrTj"])
    first = prog["accuracy"]["BMLP"]["0.0-0.1"]
    fr, lab = results["GrTj"]["BMLP"], labels["GrTj"]
    early = np.zeros(len(fr), bool)
    for k in np.unique(lab["trial"]):
        idx = np.flatnonzero(lab["trial"] == k)
        early[idx[: int(np.ceil(0.1 * (len(idx) - 1) + 1e-9))]] = True
    want = np.mean((fr.pred == lab["target"])[early & all_motion_mask(lab)])
    assert first == pytest.approx(want)


def test_grtj_table1_frames_start_at_the_recognised_gesture() -> None:
    results, labels = _fixture()
    lab = dict(labels["GrTj"])
    # trial 5 never moves: its gesture is never recognised, it adds no Table I frames
    lab["speed"] = np.where(lab["trial"] == 5, 0.0, lab["speed"])
    labels["GrTj"] = lab
    m = compute_metrics(results, labels, ORIENT)
    fr = results["GrTj"]["BMLP"]
    right = fr.pred == lab["target"]
    table1 = (lab["step"] >= 5) & (lab["segment"] != "H") & (lab["trial"] != 5)
    motion = lab["segment"] != "H"
    assert m["accuracy"]["GrTj"]["BMLP"] == pytest.approx(np.mean(right[table1]), rel=1e-12)
    block = m["grtj_gesture"]
    assert block["rule"] == {"speed_m_s": 0.02, "min_duration_s": 0.1}
    assert block["trials"] == 6 and block["trials_recognised"] == 5
    assert block["onset_s"]["median"] == pytest.approx(5 / 30, rel=1e-6)
    assert block["frames"] == {"from_gesture": 5 * 12, "all_motion": 6 * 17}
    assert block["accuracy_all_motion"]["BMLP"] == pytest.approx(np.mean(right[motion]), rel=1e-12)
    assert set(block["accuracy_all_motion"]) == {"BMLP", "BGRU", "MLP", "GRU"}


def test_grtj_needs_the_speed_labels() -> None:
    results, labels = _fixture()
    labels["GrTj"] = {k: v for k, v in labels["GrTj"].items() if k != "speed"}
    with pytest.raises(ValueError, match="speed"):
        compute_metrics(results, labels, ORIENT)


def test_mismatched_lengths_are_rejected() -> None:
    results, labels = _fixture()
    labels = dict(labels)
    labels["Clean"] = {k: v[:-1] for k, v in labels["Clean"].items()}
    with pytest.raises(ValueError, match="frames"):
        compute_metrics(results, labels, ORIENT)


def test_figures_and_report(tmp_path: Path) -> None:
    results, labels = _fixture()
    m = compute_metrics(results, labels, ORIENT)
    figs = make_figures(tmp_path, results, labels, m)
    assert set(figs) == {"fig4_full", "fig4_insf", "fig5", "fig6", "fig7", "fig8"}
    assert all(p.stat().st_size > 1000 for p in figs.values())
    _, report = write_report(tmp_path, m, figs)
    assert report.read_text().count("data:image/png;base64,") == 6
    text = report.read_text()
    assert "GrTj accuracy by reach progress" in text and "frames from t = 0" in text
    # Table I: GrTj from the recognised gesture, the all-motion row beside it
    assert '<td class="label">GrTj, all motion</td>' in text
    assert "forearm speed ≥ 0.02 m/s held for 0.1 s" in text


@pytest.mark.slow
def test_tiny_preset_end_to_end_and_resume(tmp_path: Path, tiny_experiment: TinyExperiment) -> None:
    import json
    import shutil

    from grasp.cli import main

    # The run itself is the shared tiny experiment (conftest.py): ``grasp experiment
    # --preset tiny --backbone random``; the resume runs the same command on a copy.
    doc = tiny_experiment.metrics
    assert doc["schema_version"] == 1 and doc["run"]["preset"] == "tiny"
    assert set(doc["accuracy"]) == {"Clean", "Noisy", "UfBg", "GrTj", "InSf"}
    assert set(doc["calibration"]["Clean"]) == {"BMLP", "BGRU", "MLP", "GRU"}
    assert {
        "raw",
        "temperature",
        "isotonic",
        "calnet_entropy",
        "calnet_mutual_info",
        "calnet_data_uncertainty",
    } <= set(doc["posthoc"])
    assert set(doc["extra_sensing"]["GrTj"]) == {"BMLP", "BGRU"}
    # the rendered reaches carry the speed the gesture is recognised on: every trial's is
    gesture = doc["grtj_gesture"]
    assert gesture["trials_recognised"] == gesture["trials"] > 0
    assert 0 < gesture["frames"]["from_gesture"] < gesture["frames"]["all_motion"]
    assert len(doc["claims"]) == 4
    assert any("random weights" in n for n in doc["notes"])
    for name in doc["figures"].values():
        assert (tiny_experiment.out / name).stat().st_size > 1000
    assert "data:image/png;base64," in (tiny_experiment.out / "report.html").read_text()
    # Resume: nothing is retrained, the numbers are the same.
    out = tmp_path / "exp"
    shutil.copytree(tiny_experiment.out, out, ignore=shutil.ignore_patterns("*.lock"))
    head = out / "runs" / "sytj" / "BGRU" / "head.pt"
    stamp = head.stat().st_mtime_ns
    assert main([*TINY_ARGV, "--out", str(out)]) == 0
    assert head.stat().st_mtime_ns == stamp
    again = json.loads((out / "metrics.json").read_text())
    assert again["accuracy"] == doc["accuracy"]
    assert (
        again["calibration"]["Noisy"]["BMLP"]["ece"] == doc["calibration"]["Noisy"]["BMLP"]["ece"]
    )
    # ... and every stage still reports what it cost when it ran (read back from the
    # records beside the outputs), not the moments the resumed run spent finding them.
    first, later = doc["run"]["seconds"], again["run"]["seconds"]
    for stage in ("dataset", "features", "models"):
        assert first[stage] > 0
        assert later[stage] == pytest.approx(first[stage], rel=0.02, abs=0.2)


def test_cli_rejects_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grasp.cli import main

    missing = tmp_path / "nope.pt"
    rc = main(
        ["experiment", "--preset", "tiny", "--out", str(tmp_path / "x"), "--backbone", str(missing)]
    )
    assert rc == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    f = tmp_path / "file"
    f.write_text("")
    assert main(["experiment", "--preset", "tiny", "--out", str(f)]) == 2
    assert (
        main(["experiment", "--preset", "tiny", "--out", str(tmp_path / "y"), "--workers", "0"])
        == 2
    )
    assert not (tmp_path / "y").exists()


def test_refuses_foreign_or_mismatched_folders(tmp_path: Path) -> None:
    import json

    from core.errors import UserError
    from models.experiment.pipeline import EXPERIMENT_PRESETS, run_experiment

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        run_experiment(EXPERIMENT_PRESETS["tiny"], foreign, backbone="random", progress=False)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]

    other = tmp_path / "other"
    other.mkdir()
    settings = {"preset": EXPERIMENT_PRESETS["tiny"].to_dict(), "seed": 5, "backbone": "random"}
    (other / "experiment.json").write_text(json.dumps({"settings": settings}))
    with pytest.raises(UserError, match="other settings"):
        run_experiment(EXPERIMENT_PRESETS["tiny"], other, seed=0, backbone="random", progress=False)
    assert sorted(p.name for p in other.iterdir()) == ["experiment.json"]


def test_tables_come_out_in_canonical_order() -> None:
    results, labels = _fixture()
    shuffled = {ds: dict(reversed(list(results[ds].items()))) for ds in reversed(list(results))}
    m = compute_metrics(shuffled, labels, ORIENT)
    assert list(m["accuracy"]) == ["Clean", "Noisy", "UfBg", "GrTj", "InSf"]
    assert list(m["calibration"]["Clean"]) == ["BMLP", "BGRU", "MLP", "GRU"]
    assert list(m["posthoc"]["raw"]) == ["Clean", "Noisy", "UfBg", "GrTj", "InSf"]


@pytest.mark.slow
def test_seeds_merge_and_the_same_seed_gives_the_same_metrics(
    tmp_path: Path, tiny_experiment: TinyExperiment
) -> None:
    """``--seeds`` writes one run per seed and a mean ± sd summary; its seed-0 run on the
    same dataset reproduces the separate seed-0 run (the shared tiny experiment) exactly."""
    import json

    from grasp.cli import main

    multi = tmp_path / "multi"
    argv = [*TINY_ARGV, "--out", str(multi), "--seeds", "0,1"]
    assert main([*argv, "--dataset", str(tiny_experiment.dataset)]) == 0
    summary = json.loads((multi / "metrics.json").read_text())
    assert summary["kind"] == "seed-summary" and summary["seeds"] == [0, 1]
    assert set(summary["mean"]["accuracy"]) == {"Clean", "Noisy", "UfBg", "GrTj", "InSf"}
    assert {c["seeds"] for c in summary["claims"]} == {2}
    html = (multi / "report.html").read_text()
    assert html.index("Table I") < html.index("findings") < html.index("Run settings")
    a = json.loads((multi / "seed-0" / "metrics.json").read_text())
    b = json.loads(json.dumps(tiny_experiment.metrics))  # a copy: popped below
    # The documented property (docs/evaluation.md, Reproducibility): on one machine the
    # same command gives the same frames, features and numbers, stage by stage.
    from models.experiment.reproducibility import compare_runs

    same = compare_runs(a, b)
    assert same["digests_known"] and same["parted_at"] is None, same
    assert {"clean", "train"} <= set(a["run"]["digests"]["features"])
    for doc in (a, b):
        doc.pop("run")
        doc.pop("figures")
    assert a == b
