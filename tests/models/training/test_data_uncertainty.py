"""The aleatoric head carries signal: σ² is high where labels are noisy, low elsewhere.

Known-answer test on synthetic 2-D data (four quadrant classes, one square whose labels are
drawn at random), trained with the real training loop (eq. 6 loss, early stopping) and read
out with T Monte-Carlo samples as the recognizer does.
"""

import numpy as np
import pytest

from models.inference.feature_set import FeatureSet
from models.inference.mc import MCSampler
from models.inference.uncertainty import summarize
from models.training.train import TrainConfig, train_head


def quadrants(n: int, seed: int) -> tuple[FeatureSet, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    y = (x[:, 0] > 0).astype(np.int64) * 2 + (x[:, 1] > 0).astype(np.int64)
    noisy = (x[:, 0] > 0.4) & (x[:, 1] > 0.4)  # inside class 3's quadrant
    y = np.where(noisy, rng.integers(0, 4, size=n), y)
    trials = [np.arange(s, min(s + 50, n)) for s in range(0, n, 50)]
    return FeatureSet(feats=x, targets=y, trials=trials, class_names=tuple("abcd")), noisy


def data_uncertainty(head, fs: FeatureSet, T: int = 50) -> np.ndarray:
    probs, logvar = MCSampler(head, T=T, seed=0).run_trial(fs.feats, 0)  # MLP: frames independent
    return summarize(probs, logvar).data_uncertainty


def test_sigma_squared_is_high_only_in_the_noisy_region() -> None:
    train, _ = quadrants(2000, 0)
    val, _ = quadrants(500, 1)
    cfg = TrainConfig(model="bmlp", epochs=40, patience=10, seed=0, hidden=64)
    head = train_head(cfg, train, val, num_classes=4, progress=False).head
    test, noisy = quadrants(3000, 2)
    du = data_uncertainty(head, test)
    # Clean points of class 3's quadrant (same class, same region of the plane) as the
    # fair comparison, and every clean point.
    q3 = (test.feats[:, 0] > 0) & (test.feats[:, 1] > 0) & ~noisy
    assert du[noisy].mean() > 10 * du[~noisy].mean()
    assert du[noisy].mean() > 5 * du[q3].mean()
    # The points with the top 10 % σ² lie mostly in the noisy square (it holds 9 % of them;
    # measured: 86 %).
    top = du >= np.quantile(du, 0.9)
    assert noisy[top].mean() > 0.6


@pytest.mark.slow
def test_artifacts_raise_data_uncertainty_on_rendered_frames(tmp_path) -> None:
    """On a small rendered dataset (the quick preset's training, validation and Noisy splits
    at 96 px) with the shipped ImageNet backbone, occluded and motion-blurred evident frames
    get a clearly higher data uncertainty than clean evident frames (measured: 1.9× and
    2.3×)."""
    from models.backbone.extractor import Backbone
    from models.inference.feature_set import load_feature_set
    from sim.dataset import generate, load_split
    from sim.presets import get_preset

    preset = get_preset("quick", size=96)
    generate(tmp_path, preset, seed=0, splits=["train", "val", "noisy"], progress=False)
    bb = Backbone.load(None, input_size=96)
    fs = {
        s: load_feature_set(tmp_path, s, backbone=bb, progress=False)
        for s in ("train", "val", "noisy")
    }
    cfg = TrainConfig(model="bmlp", epochs=30, patience=5, seed=0)
    head = train_head(cfg, fs["train"], fs["val"], num_classes=4, progress=False).head
    noisy = fs["noisy"]
    du = np.concatenate(
        [
            summarize(*MCSampler(head, T=30, seed=0).run_trial(noisy.feats[t], i)).data_uncertainty
            for i, t in enumerate(noisy.trials)
        ]
    )
    lab = load_split(tmp_path, "noisy").labels
    art = np.asarray(lab["artifact"]).astype(str)
    evident = np.asarray(lab["evident"], dtype=bool)  # like with like: evident frames only
    clean_evident = (art == "none") & evident
    assert clean_evident.sum() > 50
    ref = du[clean_evident].mean()
    ratios = {k: du[(art == k) & evident].mean() / ref for k in ("occlusion", "blur")}
    print("sigma^2 ratio to clean evident frames:", ratios)
    for kind, ratio in ratios.items():
        assert ratio > 1.5, (kind, ratio)
