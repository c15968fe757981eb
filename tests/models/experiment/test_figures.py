from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from models.experiment.figures import plot_cdf_grid, plot_reliability, plot_sr_npc, plot_trial_trace
from models.metrics.classification import reliability_bins
from models.metrics.decision import bin_by_npc

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _check_png(path: Path, size: tuple[int, int]) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size == size
        # not a blank canvas: something was drawn
        arr = np.asarray(im.convert("L"))
        assert arr.std() > 5


def test_trial_trace(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 60
    segs = ["A"] * 15 + ["C"] * 15 + ["E"] * 30
    out = plot_trial_trace(
        tmp_path / "fig4.png",
        entropy=rng.uniform(size=n),
        mutual_info=rng.uniform(size=n) * 0.2,
        data_uncertainty=rng.uniform(size=n),
        p_calibrated=rng.uniform(size=n),
        correct=rng.uniform(size=n) > 0.5,
        distance=np.linspace(0.8, 0.1, n),
        segments=segs,
        title="BMLP, Clean",
        size_px=(800, 900),
    )
    _check_png(out, (800, 900))


def test_trial_trace_rejects_mismatched_lengths(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="same length"):
        plot_trial_trace(
            tmp_path / "x.png",
            entropy=[0.1],
            mutual_info=[0.1, 0.2],
            data_uncertainty=[0.1],
            p_calibrated=[0.5],
            correct=[1],
            distance=[0.3],
        )
    assert not (tmp_path / "x.png").exists()


def test_cdf_grid(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    groups = {g: rng.uniform(size=50) for g in ("Evident", "Noisy", "UfBg", "UdTg", "Ambiguous")}
    groups["UdTg"] = np.array([])  # an empty group must not break the plot
    data = {"entropy": {"BMLP": groups, "BGRU": groups}, "mutual info": {"BMLP": groups}}
    out = plot_cdf_grid(tmp_path / "fig6.png", data, size_px=(900, 700))
    _check_png(out, (900, 700))


def test_reliability(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    conf = rng.uniform(size=500)
    ok = rng.uniform(size=500) < conf
    panels = {
        "BMLP calibrated": reliability_bins(conf, ok),
        "MLP softmax": reliability_bins(np.sqrt(conf), ok),
    }
    out = plot_reliability(tmp_path / "fig7.png", panels, size_px=(820, 640))
    _check_png(out, (820, 640))


def test_sr_npc(tmp_path: Path) -> None:
    npc = np.linspace(0, 12, 200)
    curve = bin_by_npc(npc, 1 - np.exp(-npc))
    panels = {"Clean": {"BMLP": curve, "MLP": curve}, "Noisy": {"BGRU": curve}}
    out = plot_sr_npc(tmp_path / "sub" / "fig8.png", panels, size_px=(820, 380))
    _check_png(out, (820, 380))
