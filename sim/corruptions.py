"""Camera corruptions of forearm-camera frames, each at five severities (after ImageNet-C,
Hendrycks & Dietterich 2019), for the corruption benchmark (``grasp robustness``).

Where :mod:`sim.artifacts` makes the artifacts of the paper's training and Noisy data,
this module makes what a cheap real camera does to a frame: compression, sensor noise,
exposure and white balance, focus, motion, resolution, lens fall-off, something in front
of the lens. Every function maps an RGB uint8 (H, W, 3) frame to a new one of the same
shape and dtype.

* Deterministic: :func:`corrupt` draws its randomness from
  ``numpy.random.default_rng([seed, crc32(name)])``, so a frame, a corruption and a seed
  give the same output on every machine and in any batch order.
* The severity changes only the strength, not the draw: a noise pattern, a blur direction,
  a colour cast's direction or an occluder's position is the same at every severity, so
  a higher severity moves the frame further from the original (tested: PSNR falls with
  severity for every corruption).
* Spatial sizes (blur radius and length) are given for a 224-pixel frame and scale with
  the frame's side, so a severity means the same view at any resolution.

======================  ==========================================================
corruption              severities 1 … 5
======================  ==========================================================
``jpeg``                JPEG quality 30, 20, 12, 8, 5
``gaussian_noise``      additive N(0, σ²), σ = 6, 12, 18, 25, 35 grey levels
``shot_noise``          photon noise (signal-dependent, variance ∝ x), 400, 200,
                        100, 50, 25 photons at white
``gamma``               darker mid-tones, x ↦ x^γ, γ = 1.3, 1.6, 1.9, 2.2, 2.5
``exposure``            over-exposure, gain 1.3, 1.6, 2.0, 2.5, 3.0 (clipped)
``white_balance``       colour cast, red × (1 ± a), blue × (1 ∓ a), a = 0.1 … 0.5
                        (warm or cool, drawn per frame)
``defocus_blur``        disc kernel, radius 1.5, 2.5, 4, 6, 9 px at 224 px
``motion_blur``         line kernel, 5, 9, 14, 20, 28 px at 224 px, random direction
``low_resolution``      down to 0.5, 0.35, 0.25, 0.16, 0.1 of the side and back up
``vignetting``          radial fall-off 1 − k·r² (r = 1 in the corners),
                        k = 0.25, 0.4, 0.55, 0.7, 0.85
``occlusion``           an opaque blob from an image edge over 8, 16, 25, 35, 45 %
                        of the frame (skin or dark tone)
======================  ==========================================================
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence

import cv2
import numpy as np

__all__ = ["CORRUPTIONS", "PARAMETERS", "SEVERITIES", "corrupt", "psnr"]

SEVERITIES: tuple[int, ...] = (1, 2, 3, 4, 5)

#: The strength of each corruption at severities 1 … 5 (see the module docstring).
PARAMETERS: dict[str, tuple[float, ...]] = {
    "jpeg": (30, 20, 12, 8, 5),
    "gaussian_noise": (6.0, 12.0, 18.0, 25.0, 35.0),
    "shot_noise": (400.0, 200.0, 100.0, 50.0, 25.0),
    "gamma": (1.3, 1.6, 1.9, 2.2, 2.5),
    "exposure": (1.3, 1.6, 2.0, 2.5, 3.0),
    "white_balance": (0.1, 0.2, 0.3, 0.4, 0.5),
    "defocus_blur": (1.5, 2.5, 4.0, 6.0, 9.0),
    "motion_blur": (5.0, 9.0, 14.0, 20.0, 28.0),
    "low_resolution": (0.5, 0.35, 0.25, 0.16, 0.1),
    "vignetting": (0.25, 0.4, 0.55, 0.7, 0.85),
    "occlusion": (0.08, 0.16, 0.25, 0.35, 0.45),
}

_REFERENCE_SIDE = 224.0


def _scale(rgb: np.ndarray) -> float:
    return min(rgb.shape[:2]) / _REFERENCE_SIDE


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _jpeg(rgb: np.ndarray, quality: float, rng: np.random.Generator) -> np.ndarray:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
    if bgr is None:  # OpenCV encodes and decodes any uint8 image
        raise RuntimeError("JPEG round trip failed")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _gaussian_noise(rgb: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    z = rng.standard_normal(rgb.shape, dtype=np.float32)
    return _u8(rgb.astype(np.float32) + sigma * z)


def _shot_noise(rgb: np.ndarray, photons: float, rng: np.random.Generator) -> np.ndarray:
    # Photon noise in its normal approximation: variance x·255/photons (in grey levels²),
    # from one normal draw per pixel shared by every severity.
    x = rgb.astype(np.float32)
    z = rng.standard_normal(rgb.shape, dtype=np.float32)
    return _u8(x + np.sqrt(x * (255.0 / photons)) * z)


def _gamma(rgb: np.ndarray, g: float, rng: np.random.Generator) -> np.ndarray:
    lut = _u8(255.0 * (np.arange(256, dtype=np.float64) / 255.0) ** g)
    return np.asarray(lut[rgb])


def _exposure(rgb: np.ndarray, gain: float, rng: np.random.Generator) -> np.ndarray:
    lut = _u8(np.arange(256, dtype=np.float64) * gain)
    return np.asarray(lut[rgb])


def _white_balance(rgb: np.ndarray, a: float, rng: np.random.Generator) -> np.ndarray:
    sign = 1.0 if rng.random() < 0.5 else -1.0  # warm or cool
    gains = np.array([1.0 + sign * a, 1.0, 1.0 - sign * a], dtype=np.float32)
    return _u8(rgb.astype(np.float32) * gains)


def _defocus_blur(rgb: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
    r = radius * _scale(rgb)
    n = max(1, math.ceil(r))
    yy, xx = np.mgrid[-n : n + 1, -n : n + 1]
    # Anti-aliased disc: the share of each pixel inside the circle, from its distance.
    kernel = np.clip(r + 0.5 - np.hypot(xx, yy), 0.0, 1.0).astype(np.float32)
    kernel /= kernel.sum()
    return np.asarray(cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REFLECT))


def _motion_blur(rgb: np.ndarray, length: float, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0.0, math.pi)
    n = max(1.0, length * _scale(rgb))
    half = math.ceil(n / 2)
    size = 2 * half + 1
    kernel = np.zeros((size, size), dtype=np.float32)
    # A line of length n through the centre, drawn with bilinear weights.
    for t in np.linspace(-n / 2, n / 2, 4 * size):
        x, y = half + t * math.cos(angle), half + t * math.sin(angle)
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        for dx, dy, wgt in (
            (0, 0, (1 - fx) * (1 - fy)),
            (1, 0, fx * (1 - fy)),
            (0, 1, (1 - fx) * fy),
            (1, 1, fx * fy),
        ):
            if 0 <= x0 + dx < size and 0 <= y0 + dy < size:
                kernel[y0 + dy, x0 + dx] += wgt
    kernel /= kernel.sum()
    return np.asarray(cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REFLECT))


def _low_resolution(rgb: np.ndarray, factor: float, rng: np.random.Generator) -> np.ndarray:
    h, w = rgb.shape[:2]
    small = cv2.resize(
        rgb, (max(1, round(w * factor)), max(1, round(h * factor))), interpolation=cv2.INTER_AREA
    )
    return np.asarray(cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR))


def _vignetting(rgb: np.ndarray, k: float, rng: np.random.Generator) -> np.ndarray:
    h, w = rgb.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx + 0.5) / w - 0.5) ** 2 + ((yy + 0.5) / h - 0.5) ** 2
    fall = 1.0 - k * r2 / 0.5  # r = 1 in the corners
    return _u8(rgb.astype(np.float32) * fall[..., None])


def _occlusion(rgb: np.ndarray, area: float, rng: np.random.Generator) -> np.ndarray:
    h, w = rgb.shape[:2]
    edge = int(rng.integers(4))
    along = rng.uniform(0.2, 0.8)
    aspect = rng.uniform(0.6, 1.6)  # width / height of the blob
    skin = rng.random() < 0.5
    if skin:
        colour = np.array([rng.uniform(150, 230), rng.uniform(100, 170), rng.uniform(80, 140)])
    else:
        colour = np.full(3, rng.uniform(15, 70)) + rng.uniform(-10, 10, size=3)
    # The blob's centre sits on the chosen edge; its size grows until it covers ``area``.
    cx, cy = {0: (0.0, along * h), 1: (w, along * h), 2: (along * w, 0.0), 3: (along * w, h)}[edge]
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = ((xx + 0.5 - cx) / aspect) ** 2 + (yy + 0.5 - cy) ** 2
    # Cover exactly the ``area`` share of pixels nearest the centre (ties broken in order).
    n = round(area * h * w)
    mask = np.zeros(h * w, dtype=bool)
    if n > 0:
        mask[np.argsort(d2.reshape(-1), kind="stable")[:n]] = True
    out = rgb.copy()
    out.reshape(-1, 3)[mask] = _u8(colour)
    return out


_FUNCTIONS: dict[str, Callable[[np.ndarray, float, np.random.Generator], np.ndarray]] = {
    "jpeg": _jpeg,
    "gaussian_noise": _gaussian_noise,
    "shot_noise": _shot_noise,
    "gamma": _gamma,
    "exposure": _exposure,
    "white_balance": _white_balance,
    "defocus_blur": _defocus_blur,
    "motion_blur": _motion_blur,
    "low_resolution": _low_resolution,
    "vignetting": _vignetting,
    "occlusion": _occlusion,
}

#: Every corruption, in table order.
CORRUPTIONS: tuple[str, ...] = tuple(PARAMETERS)
assert set(CORRUPTIONS) == set(_FUNCTIONS)


def corrupt(
    rgb: np.ndarray, name: str, severity: int, *, seed: int | Sequence[int] = 0
) -> np.ndarray:
    """``rgb`` (uint8, H×W×3) with corruption ``name`` at ``severity`` (1–5; 0 returns a
    copy). ``seed`` (an int or a sequence of ints, e.g. ``(benchmark seed, frame id)``)
    fixes every random choice; the same seed gives the same draw at every severity."""
    if name not in _FUNCTIONS:
        raise ValueError(f"unknown corruption {name!r}; choose from {', '.join(CORRUPTIONS)}")
    if not isinstance(severity, int | np.integer) or not 0 <= severity <= len(SEVERITIES):
        raise ValueError(
            f"severity must be an integer from 0 to {len(SEVERITIES)}; got {severity!r}"
        )
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"frames must be uint8 RGB (H, W, 3); got {img.dtype} {img.shape}")
    if severity == 0:
        return img.copy()
    seeds = [int(seed)] if isinstance(seed, int | np.integer) else [int(s) for s in seed]
    rng = np.random.default_rng([*seeds, zlib.crc32(name.encode())])
    out = _FUNCTIONS[name](np.ascontiguousarray(img), float(PARAMETERS[name][severity - 1]), rng)
    return np.ascontiguousarray(out, dtype=np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 images, dB (inf when equal)."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0**2 / mse)
