from pathlib import Path

import numpy as np
import pytest
import torch

from core.errors import UserError
from core.frame import Frame
from models.catalog import HEAD_KINDS
from models.inference.calibration import Calibrator
from models.inference.checkpoint import CheckpointError, RunConfig, save_calibrator, save_run
from models.inference.estimate import Estimate, Recognizer
from models.inference.heads import HeadSpec, build_head
from models.inference.mc import (
    FAST_PATH_ATOL,
    FAST_PATH_RTOL,
    MCSampler,
    draw_masks,
    reference_samples,
)
from models.inference.recognizer import load_recognizer
from models.inference.uncertainty import softmax

D = 12


class FakeBackbone:
    """Deterministic stand-in: per-channel means of a 2×2 grid as 12 features."""

    id = "fake-backbone"
    input_size = 32
    feature_dim = D

    def features(self, rgb_batch: np.ndarray) -> np.ndarray:
        rgb = rgb_batch[None] if rgb_batch.ndim == 3 else rgb_batch
        n, h, w, _ = rgb.shape
        g = rgb[:, : h // 2 * 2, : w // 2 * 2].reshape(n, 2, h // 2, 2, w // 2, 3)
        return (g.mean(axis=(2, 4)).reshape(n, D) / 255.0).astype(np.float32)

    def timed_features(self, rgb: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        return self.features(rgb), {"preprocess": 0.0, "backbone": 0.0}


def make_run(tmp: Path, kind: str, *, calibrated: bool = True, extra_dim: int = 0) -> Path:
    spec = HeadSpec(kind, in_dim=D + extra_dim, num_classes=3, hidden=16)
    cfg = RunConfig(
        head=spec,
        class_names=("cup", "box", "ball"),
        feature_dim=D,
        backbone_id="fake-backbone",
        input_size=32,
        extra=("velocity",) if extra_dim else (),
        extra_dim=extra_dim,
    )
    torch.manual_seed(0)
    head = build_head(spec)
    with torch.no_grad():  # make the head confident enough that samples differ visibly
        for p in head.parameters():
            p.mul_(4.0)
    save_run(tmp, cfg, head)
    if calibrated and spec.bayesian:
        save_calibrator(tmp, Calibrator())
    return tmp


def trials_fixture() -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(17, D)).astype(np.float32)
    return feats, [np.arange(0, 6), np.arange(6, 7), np.arange(7, 17)]


@pytest.mark.parametrize("kind", HEAD_KINDS)
def test_streaming_equals_batch(tmp_path: Path, kind: str) -> None:
    run = make_run(tmp_path, kind)
    feats, trials = trials_fixture()
    batch = load_recognizer(run, backbone=FakeBackbone(), T=30, seed=7).evaluate_trials(
        feats, trials
    )
    rec = load_recognizer(run, backbone=FakeBackbone(), T=30, seed=7)
    rows = []
    for idx in trials:
        rec.reset()
        rows += [rec.step_features(feats[i]) for i in idx]
    tol = {"atol": FAST_PATH_ATOL, "rtol": FAST_PATH_RTOL}
    np.testing.assert_allclose([e.probs for e in rows], batch.probs, **tol)
    np.testing.assert_allclose([e.entropy for e in rows], batch.entropy, **tol)
    np.testing.assert_allclose([e.mutual_info for e in rows], batch.mutual_info, **tol)
    np.testing.assert_allclose([e.data_uncertainty for e in rows], batch.data_uncertainty, **tol)
    np.testing.assert_allclose([e.p_calibrated for e in rows], batch.p_calibrated, **tol)
    assert [e.target for e in rows] == batch.target.tolist()


@pytest.mark.parametrize("kind", HEAD_KINDS)
def test_fast_path_equals_torch_reference(kind: str) -> None:
    spec = HeadSpec(kind, in_dim=D, num_classes=3, hidden=16)
    torch.manual_seed(1)
    head = build_head(spec)
    feats, _ = trials_fixture()
    sampler = MCSampler(head, T=25, seed=3)
    fast_p, fast_lv = sampler.run_trial(feats, 4)
    rng = np.random.default_rng([3, 4])
    masks = None
    if spec.bayesian:
        masks = draw_masks(rng, spec, (25,) if spec.recurrent else (len(feats), 25))
    ref_logits, ref_lv = reference_samples(head, feats, masks)
    tol = {"atol": FAST_PATH_ATOL, "rtol": FAST_PATH_RTOL}
    np.testing.assert_allclose(fast_p, softmax(ref_logits.astype(np.float64)), **tol)
    if spec.bayesian:
        assert fast_lv is not None and ref_lv is not None
        np.testing.assert_allclose(fast_lv, ref_lv, **tol)
    else:
        assert fast_lv is None


def test_seeded_determinism_and_seed_matters(tmp_path: Path) -> None:
    run = make_run(tmp_path, "bmlp")
    feats, trials = trials_fixture()
    a = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=1).evaluate_trials(feats, trials)
    b = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=1).evaluate_trials(feats, trials)
    c = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=2).evaluate_trials(feats, trials)
    np.testing.assert_array_equal(a.probs, b.probs)
    assert not np.allclose(a.mutual_info, c.mutual_info)


def test_step_on_frames_gives_full_estimate(tmp_path: Path) -> None:
    rec = load_recognizer(make_run(tmp_path, "bgru"), backbone=FakeBackbone(), T=10)
    assert isinstance(rec, Recognizer)
    rec.reset()
    rgb = np.random.default_rng(0).integers(0, 255, (40, 48, 3), dtype=np.uint8)
    est = rec.step(Frame(rgb=rgb, t=0.0, index=5))
    assert isinstance(est, Estimate)
    assert set(est.latency_ms) == {"preprocess", "backbone", "head", "calibration", "total"}
    assert abs(sum(est.probs) - 1) < 1e-9 and est.target_name == rec.class_names[est.target]
    assert 0 < est.p_calibrated < 1 and est.frame_index == 5 and est.model == "bgru"
    assert est.entropy >= est.mutual_info >= 0 and est.data_uncertainty > 0
    assert isinstance(est.to_dict()["probs"], tuple)


def test_baselines_use_max_softmax(tmp_path: Path) -> None:
    rec = load_recognizer(make_run(tmp_path, "mlp"), backbone=FakeBackbone())
    assert rec.T == 1
    est = rec.step_features(np.ones(D, dtype=np.float32))
    assert est.mutual_info == 0 and est.data_uncertainty == 0
    assert est.p_calibrated == pytest.approx(max(est.probs))


def test_bad_inputs_are_user_errors(tmp_path: Path) -> None:
    rec = load_recognizer(make_run(tmp_path, "bmlp"), backbone=FakeBackbone())
    with pytest.raises(UserError, match="too small"):
        rec.step(Frame(rgb=np.zeros((4, 4, 3), np.uint8), t=0.0))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        rec.step(Frame(rgb=np.zeros((32, 32, 4), np.uint8), t=0.0))
    with pytest.raises(UserError, match="needs 12"):
        rec.step_features(np.zeros(7, dtype=np.float32))


def test_extra_velocity_comes_from_frame_meta(tmp_path: Path) -> None:
    rec = load_recognizer(make_run(tmp_path, "bmlp", extra_dim=3), backbone=FakeBackbone())
    rgb = np.zeros((32, 32, 3), np.uint8)
    with pytest.raises(UserError, match="velocity"):
        rec.step(Frame(rgb=rgb, t=0.0))
    est = rec.step(Frame(rgb=rgb, t=0.0, meta={"velocity": [0.1, 0.0, -0.2]}))
    assert len(est.probs) == 3


def test_backbone_mismatch_is_refused(tmp_path: Path) -> None:
    run = make_run(tmp_path, "bmlp")

    class Other(FakeBackbone):
        id = "other"

    with pytest.raises(CheckpointError, match="backbone fake-backbone"):
        load_recognizer(run, backbone=Other())


def test_single_thread_blas_restores_thread_count() -> None:
    from models.inference.mc import _openblas_threads, single_thread_blas

    ctl = _openblas_threads()
    if ctl is None:
        pytest.skip("NumPy is not linked to OpenBLAS here")
    get, _ = ctl
    before = get()
    with single_thread_blas():
        assert get() == 1
    assert get() == before


def test_mc_sampling_needs_dropout() -> None:
    head = build_head(HeadSpec("bmlp", in_dim=D, num_classes=3, dropout=0.0))
    with pytest.raises(ValueError, match="dropout > 0"):
        MCSampler(head, T=10)
    MCSampler(build_head(HeadSpec("mlp", in_dim=D, num_classes=3, dropout=0.0)), T=10)


@pytest.mark.parametrize("kind", ["bmlp", "bgru"])
def test_reset_to_a_numbered_trial_equals_counting_resets(tmp_path: Path, kind: str) -> None:
    """Estimates name their trial and step; reset(trial=k) gives trial k's masks, as a
    recognizer that went through k resets (what replaying a recording relies on)."""
    run = make_run(tmp_path, kind)
    feats, _ = trials_fixture()
    a = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=3)
    for _ in range(3):
        a.reset()
    ea = [a.step_features(f) for f in feats[:5]]
    b = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=3)
    b.reset(trial=2)
    eb = [b.step_features(f) for f in feats[:5]]
    assert [e.probs for e in ea] == [e.probs for e in eb]
    assert [(e.trial, e.trial_step) for e in eb] == [(2, i) for i in range(5)]
    c = load_recognizer(run, backbone=FakeBackbone(), T=20, seed=3)
    c.reset(trial=1)
    assert c.step_features(feats[0]).probs != ea[0].probs
    with pytest.raises(UserError):
        c.reset(trial=-1)


@pytest.mark.parametrize("kind", ["bmlp", "bgru"])
def test_calibrated_probability_never_exceeds_max_p_star(tmp_path: Path, kind: str) -> None:
    """A calibration network that says 'certainly right' is capped at the head's own max
    p* (the issue measured p̂ 0.82 with max p* 0.55)."""
    run = make_run(tmp_path, kind, calibrated=False)
    cal = Calibrator()
    with torch.no_grad():
        cal.fc3.weight.zero_()
        cal.fc3.bias.fill_(30.0)  # p̂ = 1 − 1e-6 for every input
    save_calibrator(run, cal)
    rec = load_recognizer(run, load_backbone=False, T=20)
    feats, trials = trials_fixture()
    ev = rec.evaluate_trials(feats, trials)
    top = ev.probs.max(axis=1)
    assert (top < 0.99).any()  # the cap matters on this head
    assert np.all(ev.p_calibrated <= top)
    assert ev.p_calibrated == pytest.approx(top)
    rec.reset()
    est = rec.step_features(feats[0])
    assert est.p_calibrated <= max(est.probs)
