import numpy as np
import pytest
import torch

from models.inference.feature_set import FeatureSet, extra_from_meta
from models.inference.mc import MCSampler
from models.inference.uncertainty import summarize
from models.training.train import TrainConfig, score, train_head

K, D = 4, 16


def centers() -> np.ndarray:
    return np.random.default_rng(123).normal(0, 3, size=(K, D)).astype(np.float32)


def cluster_set(n_per_class: int, seed: int) -> FeatureSet:
    """Separable clusters; each class's frames form trials of 10 frames."""
    rng = np.random.default_rng(seed)
    c = centers()
    y = np.repeat(np.arange(K), n_per_class)
    x = c[y] + rng.normal(0, 0.7, size=(len(y), D)).astype(np.float32)
    trials = [np.arange(s, s + 10) for s in range(0, len(y), 10)]
    return FeatureSet(feats=x, targets=y, trials=trials, class_names=("a", "b", "c", "d"))


def reach_set(n_trials_per_class: int, seed: int, length: int = 12) -> FeatureSet:
    """Trials that start ambiguous (all targets' mean) and end at the target's cluster."""
    rng = np.random.default_rng(seed)
    c = centers()
    xs, ys, evident, trials = [], [], [], []
    for target in range(K):
        for _ in range(n_trials_per_class):
            a = np.linspace(0, 1, length)[:, None]
            x = (1 - a) * c.mean(axis=0) + a * c[target]
            xs.append(x + rng.normal(0, 0.7, size=x.shape))
            ys.append(np.full(length, target))
            evident.append(a[:, 0] > 0.5)
            start = sum(len(t) for t in trials)
            trials.append(np.arange(start, start + length))
    return FeatureSet(
        feats=np.concatenate(xs),
        targets=np.concatenate(ys),
        trials=trials,
        evident=np.concatenate(evident),
    )


@pytest.mark.parametrize("kind", ["bmlp", "mlp"])
def test_separable_features_reach_high_accuracy(kind: str) -> None:
    cfg = TrainConfig(model=kind, epochs=15, patience=5, seed=0)
    res = train_head(cfg, cluster_set(60, 0), cluster_set(20, 1), progress=False)
    assert score(res.head, cluster_set(20, 2))["accuracy"] > 0.97
    assert 1 <= res.best_epoch <= len(res.history) <= 15


def test_bayesian_entropy_higher_on_ambiguous_points() -> None:
    cfg = TrainConfig(model="bmlp", epochs=15, patience=5, seed=0)
    head = train_head(cfg, cluster_set(60, 0), cluster_set(20, 1), progress=False).head
    c = centers()
    mid = np.stack([(c[i] + c[j]) / 2 for i in range(K) for j in range(i + 1, K)])
    s = MCSampler(head, T=100, seed=0)
    m_clear = summarize(*s.run_trial(c, 0))
    m_amb = summarize(*s.run_trial(mid, 1))
    assert m_amb.entropy.mean() > 3 * m_clear.entropy.mean()
    assert m_amb.mutual_info.mean() > m_clear.mutual_info.mean()


@pytest.mark.parametrize("kind", ["bgru", "gru"])
def test_recurrent_heads_learn_reaches(kind: str) -> None:
    cfg = TrainConfig(model=kind, epochs=25, patience=25, seed=0, batch_size=16)
    res = train_head(cfg, reach_set(12, 0), reach_set(4, 1), progress=False)
    s = score(res.head, reach_set(4, 2))
    assert s["accuracy_evident"] > 0.95
    assert s["accuracy"] > 0.6


def test_training_is_seeded() -> None:
    cfg = TrainConfig(model="bmlp", epochs=2, seed=3)
    a = train_head(cfg, cluster_set(10, 0), cluster_set(5, 1), progress=False).head
    b = train_head(cfg, cluster_set(10, 0), cluster_set(5, 1), progress=False).head
    for k, v in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[k], v)


def test_early_stopping_keeps_best_epoch() -> None:
    cfg = TrainConfig(model="mlp", epochs=200, patience=2, seed=0, lr=0.05)
    res = train_head(cfg, cluster_set(10, 0), cluster_set(5, 1), progress=False)
    assert len(res.history) < 200
    best_ce = min(h["val_ce"] for h in res.history)
    assert res.best["val_ce"] <= best_ce + 1e-5  # improvements below 1e-5 do not count
    assert score(res.head, cluster_set(5, 1))["ce"] == pytest.approx(res.best["val_ce"], rel=1e-4)


def test_extra_velocity_plumbing() -> None:
    fs = cluster_set(5, 0)
    vel = np.random.default_rng(0).normal(size=(len(fs), 3))
    fx = fs.with_extra(("velocity",), vel)
    assert fx.dim == D + 3 and fx.extra_dim == 3 and fx.extra_names == ("velocity",)
    np.testing.assert_allclose(fx.feats[:, D:], vel.astype(np.float32))
    res = train_head(TrainConfig(model="bmlp", epochs=1), fx, fx, progress=False)
    assert res.head.spec.in_dim == D + 3
    np.testing.assert_allclose(
        extra_from_meta(("velocity",), {"velocity": (1, 2, 3)}, 3), [1.0, 2.0, 3.0]
    )
    with pytest.raises(ValueError, match=r"needs frame\.meta"):
        extra_from_meta(("velocity",), {}, 3)


def test_mismatched_splits_are_rejected() -> None:
    a = cluster_set(5, 0)
    b = a.with_extra(("velocity",), np.zeros((len(a), 2)))
    with pytest.raises(ValueError, match="dims"):
        train_head(TrainConfig(epochs=1), a, b, progress=False)


def test_cli_train_calibrate_predict(tmp_path, monkeypatch, capsys) -> None:
    import json

    from PIL import Image

    import models.cli.heads as mcli
    import models.inference.feature_set as mtrain
    from grasp.cli import main
    from tests.models.inference.test_recognizer import FakeBackbone

    bb = FakeBackbone()

    def fake_features(root, split, *, backbone, extra=(), progress=True):
        rng = np.random.default_rng(0 if split == "train" else 1)
        c = rng.normal(0, 0.3, size=(3, 12)) + 0.5
        y = np.repeat(np.arange(3), 30)
        x = c[y] + rng.normal(0, 0.02, size=(len(y), 12))
        fs = FeatureSet(
            feats=x,
            targets=y,
            trials=[np.arange(s, s + 10) for s in range(0, len(y), 10)],
            class_names=("cup", "box", "ball"),
        )
        if extra:
            fs = fs.with_extra(("velocity",), rng.normal(size=(len(y), 3)))
        return fs

    monkeypatch.setattr(mtrain, "load_feature_set", fake_features)
    monkeypatch.setattr(mcli, "_load_backbone", lambda path, size=None: bb)
    data = tmp_path / "data"
    data.mkdir()
    run = tmp_path / "run"
    args = ["train", "--model", "bmlp", "--data", str(data), "--out", str(run)]
    assert main([*args, "--epochs", "3", "--T", "10"]) == 0
    assert {"config.json", "head.pt", "metrics.json"} <= {p.name for p in run.iterdir()}
    metrics = json.loads((run / "metrics.json").read_text())
    assert 0 <= metrics["mc"]["val_accuracy"] <= 1 and metrics["best_epoch"] >= 1
    assert main([*args, "--epochs", "1"]) == 2  # RUN exists and is not empty
    assert "not empty" in capsys.readouterr().err
    assert main(["calibrate", "--run", str(run), "--data", str(data), "--epochs", "3"]) == 0
    assert (run / "calibrator.pt").exists()
    capsys.readouterr()
    assert (
        main(["evaluate", "--run", str(run), "--data", str(data), "--splits", "train", "--json"])
        == 0
    )
    ev = json.loads(capsys.readouterr().out)
    (row,) = ev["splits"]
    assert row["split"] == "train" and row["frames"] == 90
    assert row["accuracy"] > 0.5  # well above chance (1/3) on the clusters it was trained on
    assert 0 <= row["ece"] <= row["mce"] <= 1
    assert "accuracy_by_progress" not in row  # only human-like (GrTj) splits have it
    # 9 trials of 10 frames: the arm halts on the last frame, the gesture is recognised on
    # the third
    step = np.arange(90) % 10
    monkeypatch.setattr(
        mcli, "_grtj_masks", lambda data, split: (step != 9, (step >= 2) & (step != 9))
    )
    capsys.readouterr()
    assert main(["evaluate", "--run", str(run), "--data", str(data), "--splits", "grtj_clean"]) == 0
    text = capsys.readouterr().out
    assert "all motion by trial progress" in text and "0.9-1.0" not in text
    assert "on 63 frames; all motion (from the first frame)" in text and "on 81 frames" in text
    assert (
        main(
            ["evaluate", "--run", str(run), "--data", str(data), "--splits", "grtj_clean", "--json"]
        )
        == 0
    )
    (row,) = json.loads(capsys.readouterr().out)["splits"]
    prog = row["accuracy_by_progress"]
    # the last frame of each trial left out: one frame per bin per trial
    assert list(prog) == [f"{k / 10:.1f}-{(k + 1) / 10:.1f}" for k in range(9)]
    assert all(v["frames"] == 9 for v in prog.values())
    assert [v["frames_from_gesture"] for v in prog.values()] == [0, 0] + [9] * 7
    assert row["frames_table1"] == 63 and row["frames_all_motion"] == 81
    assert row["gesture_rule"] == {"speed_m_s": 0.02, "min_duration_s": 0.1}
    # all motion = the frames from t = 0 and the 18 before it, weighted by their counts
    right_from_t0 = row["accuracy_table1"] * 63
    assert 0 <= row["accuracy_all_motion"] * 81 - right_from_t0 <= 18 + 1e-9
    img = tmp_path / "view.png"
    Image.fromarray(np.full((32, 32, 3), 128, np.uint8)).save(img)
    capsys.readouterr()
    assert main(["predict", "--run", str(run), "--image", str(img), "--T", "5"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert est["model"] == "bmlp" and 0 < est["p_calibrated"] < 1 and len(est["probs"]) == 3
    assert main(["predict", "--run", str(run), "--image", str(tmp_path / "nope.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cli_refuses_to_calibrate_a_baseline(tmp_path, capsys) -> None:
    from grasp.cli import main
    from tests.models.inference.test_recognizer import make_run

    run = make_run(tmp_path / "mlp", "mlp")
    assert main(["calibrate", "--run", str(run), "--data", str(tmp_path)]) == 2
    assert "baseline" in capsys.readouterr().err


def test_load_feature_set_reads_dataset_splits(tmp_path, monkeypatch) -> None:
    import models.backbone.features
    import sim.dataset
    from core.errors import UserError
    from models.inference.feature_set import load_feature_set

    n = 7
    labels = {
        "trial": np.array([0, 0, 0, 1, 1, 1, 1]),
        "target": np.array([2, 2, 2, 1, 1, 1, 1], dtype=np.int16),
        "evident": np.array([0, 0, 1, 0, 0, 1, 1], dtype=bool),
        "vel_x": np.arange(n, dtype=np.float32),
        "vel_y": np.zeros(n, dtype=np.float32),
        "vel_z": -np.arange(n, dtype=np.float32),
        "speed": np.ones(n, dtype=np.float32),
    }

    class FakeSplit:
        def __init__(self) -> None:
            self.labels = labels

        def trials(self):
            yield 0, slice(0, 3)
            yield 1, slice(3, 7)

    feats = np.random.default_rng(0).normal(size=(n, 5)).astype(np.float32)
    monkeypatch.setattr(sim.dataset, "load_split", lambda root, name: FakeSplit())
    monkeypatch.setattr(sim.dataset, "read_manifest", lambda root: {"class_names": ["a", "b", "c"]})
    monkeypatch.setattr(
        models.backbone.features, "extract_features", lambda root, s, bb, progress: feats
    )
    fs = load_feature_set(tmp_path, "train", backbone=None)
    assert fs.class_names == ("a", "b", "c") and fs.dim == 5
    assert [t.tolist() for t in fs.trials] == [[0, 1, 2], [3, 4, 5, 6]]
    assert fs.targets.dtype == np.int64 and fs.evident is not None and fs.evident.sum() == 3
    fv = load_feature_set(tmp_path, "train", backbone=None, extra=("velocity",))
    assert fv.dim == 8 and fv.extra_names == ("velocity",)
    np.testing.assert_array_equal(fv.feats[:, 5], labels["vel_x"])
    np.testing.assert_array_equal(fv.feats[:, 7], labels["vel_z"])
    with pytest.raises(UserError, match="unknown extra input"):
        load_feature_set(tmp_path, "train", backbone=None, extra=("imu",))


@pytest.mark.parametrize("cmd", ["train", "calibrate", "evaluate", "predict"])
def test_cli_help_has_examples(cmd: str, capsys) -> None:
    from grasp.cli import main

    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "examples:" in capsys.readouterr().out


def test_predict_holds_the_view_for_a_recurrent_head(tmp_path, monkeypatch, capsys) -> None:
    """A recurrent head sees the image as a view held for HELD_VIEW_FRAMES frames (its
    estimate after the last), a frame-wise head as one frame; --frames 1 is a one-frame
    reach. Checked against the recognizer stepped by hand with the same seed."""
    import json

    from PIL import Image

    import models.cli.heads as mcli
    from core.frame import Frame
    from grasp.cli import main
    from models.inference.recognizer import load_recognizer
    from tests.models.inference.test_recognizer import FakeBackbone, make_run

    bb = FakeBackbone()
    monkeypatch.setattr(mcli, "_load_backbone", lambda path, size=None: bb)
    rgb = np.random.default_rng(0).integers(0, 256, size=(32, 32, 3), dtype=np.uint8)
    img = tmp_path / "view.png"
    Image.fromarray(rgb).save(img)

    def by_hand(run, n: int) -> list[float]:
        rec = load_recognizer(run, backbone=bb, T=5, seed=0)
        rec.reset()
        for k in range(n):
            est = rec.step(Frame(rgb=rgb, t=k / mcli.HELD_VIEW_FPS, source="x", meta={}))
        return [float(p) for p in est.to_dict()["probs"]]

    def predict(run, *extra: str) -> dict:
        capsys.readouterr()
        argv = ["predict", "--run", str(run), "--image", str(img), "--T", "5", "--seed", "0"]
        assert main([*argv, *extra]) == 0
        return json.loads(capsys.readouterr().out)

    gru = make_run(tmp_path / "bgru", "bgru")
    held = predict(gru)
    assert held["frames"] == mcli.HELD_VIEW_FRAMES > 1
    assert held["probs"] == pytest.approx(by_hand(gru, mcli.HELD_VIEW_FRAMES), rel=1e-5)
    one = predict(gru, "--frames", "1")
    assert one["frames"] == 1
    assert one["probs"] == pytest.approx(by_hand(gru, 1), rel=1e-5)
    assert one["probs"] != pytest.approx(held["probs"], rel=1e-3)  # the state matters
    mlp = make_run(tmp_path / "bmlp", "bmlp")
    assert predict(mlp)["frames"] == 1
