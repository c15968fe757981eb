"""Camera corruptions: each is deterministic, and its severity is monotone (PSNR falls)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim.corruptions import CORRUPTIONS, PARAMETERS, SEVERITIES, corrupt, psnr


def _scene(size: int = 112) -> np.ndarray:
    """A small textured RGB frame: gradients, edges and a bright and a dark patch."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    img = np.stack(
        [
            60 + 120 * xx / size,
            80 + 100 * yy / size,
            120 + 60 * np.sin(xx / 7.0) * np.cos(yy / 9.0),
        ],
        axis=-1,
    )
    a, b, c, d = (round(size * f) for f in (0.23, 0.47, 0.55, 0.71))  # off any block grid
    img[a:b, a:b] = (230, 220, 200)
    img[c:, c:d] = (20, 30, 25)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_every_corruption_has_five_severities() -> None:
    assert len(CORRUPTIONS) >= 10 and SEVERITIES == (1, 2, 3, 4, 5)
    assert all(len(PARAMETERS[c]) == len(SEVERITIES) for c in CORRUPTIONS)


@pytest.mark.parametrize("name", CORRUPTIONS)
def test_psnr_falls_with_severity(name: str) -> None:
    img = _scene()
    values = [psnr(img, corrupt(img, name, s, seed=(3, 17))) for s in SEVERITIES]
    assert all(math.isfinite(v) for v in values), values
    assert all(a > b for a, b in itertools.pairwise(values)), values


@pytest.mark.parametrize("name", CORRUPTIONS)
def test_deterministic_same_shape_and_dtype(name: str) -> None:
    img = _scene()
    a = corrupt(img, name, 3, seed=(0, 5))
    b = corrupt(img.copy(), name, 3, seed=(0, 5))
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b)
    assert np.array_equal(corrupt(img, name, 0, seed=1), img)


def test_the_seed_draws_the_random_choices() -> None:
    img = _scene()
    for name in ("gaussian_noise", "shot_noise", "motion_blur", "occlusion"):
        draws = {corrupt(img, name, 4, seed=(0, i)).tobytes() for i in range(4)}
        assert len(draws) > 1, name


def test_occlusion_covers_the_share_of_the_frame_it_says() -> None:
    img = np.full((50, 40, 3), 128, np.uint8)  # the occluder's tones differ from mid-grey
    for s, share in zip(SEVERITIES, PARAMETERS["occlusion"], strict=True):
        changed = np.any(corrupt(img, "occlusion", s, seed=2) != img, axis=-1).mean()
        assert changed == pytest.approx(share, rel=0.02, abs=1.0 / img[..., 0].size)


def test_bad_arguments_are_refused() -> None:
    img = _scene(16)
    with pytest.raises(ValueError, match="unknown corruption"):
        corrupt(img, "fog", 1)
    with pytest.raises(ValueError, match="severity"):
        corrupt(img, "jpeg", 6)
    with pytest.raises(ValueError, match="uint8"):
        corrupt(img.astype(np.float32), "jpeg", 1)
