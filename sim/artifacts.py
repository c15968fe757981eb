"""Image artifacts of Section III-A: occlusion, task-irrelevant frames, motion blur, illumination.

Each frame of a dataset gets at most one artifact, drawn independently per frame: with
probability ``rate`` one of the four kinds (uniformly), else ``"none"``. The paper uses a
rate of 10% for training data and 80% for the Noisy test set.

* ``occlusion``: an opaque blob (an ellipse entering from an image edge, like a hand or an
  object passing in front of the lens) covering 12–40% of the image, in a random skin or
  dark tone with a soft shading gradient. Pixels outside the blob are untouched.
* ``irrelevant``: the frame is re-rendered with the camera turned to a random orientation
  35°–150° away from its on-path forward vector (the arm looks somewhere else for a moment).
  The renderer is supplied by the caller as a function ``forward -> image``, so this module
  needs no simulator.
* ``blur``: a linear motion-blur kernel along the image-space motion direction. The direction
  and length come from the camera velocity projected into the image (pixel speed ≈
  f·|v⊥|/distance over an exposure of ``exposure_frames`` frame periods); when the camera
  barely moves, a random direction and length are used.
* ``illumination``: a global gain (darker 0.35–0.7× or brighter 1.4–2.0×), a gamma of
  0.7–1.4 and a ±10% colour cast, applied in image space.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

NONE = "none"
ARTIFACT_KINDS: tuple[str, ...] = ("occlusion", "irrelevant", "blur", "illumination")
ALL_LABELS: tuple[str, ...] = (NONE, *ARTIFACT_KINDS)

_UP = np.array([0.0, 0.0, 1.0])

Renderer = Callable[[np.ndarray], np.ndarray]


def draw_artifacts(n: int, rate: float, rng: np.random.Generator) -> np.ndarray:
    """Per-frame artifact labels for ``n`` frames: each frame gets one with probability ``rate``."""
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"rate must be in [0, 1]; got {rate}")
    hit = rng.random(n) < rate
    kinds = rng.integers(len(ARTIFACT_KINDS), size=n)
    out = np.full(n, NONE, dtype="<U12")
    out[hit] = np.asarray(ARTIFACT_KINDS)[kinds[hit]]
    return out


# --------------------------------------------------------------------------- occlusion


def occlusion_mask(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A boolean mask of an elliptical blob entering from a random edge (12–40% of the area)."""
    for _ in range(20):
        edge = int(rng.integers(4))
        ax = rng.uniform(0.3, 0.75) * width
        ay = rng.uniform(0.3, 0.75) * height
        along = rng.uniform(0.15, 0.85)
        depth = rng.uniform(0.0, 0.35)
        if edge == 0:  # left
            cx, cy = -ax * (1 - depth) + ax * 0.6, along * height
        elif edge == 1:  # right
            cx, cy = width + ax * (1 - depth) - ax * 0.6, along * height
        elif edge == 2:  # top
            cx, cy = along * width, -ay * (1 - depth) + ay * 0.6
        else:  # bottom
            cx, cy = along * width, height + ay * (1 - depth) - ay * 0.6
        yy, xx = np.mgrid[0:height, 0:width]
        angle = rng.uniform(-0.5, 0.5)
        ca, sa = math.cos(angle), math.sin(angle)
        dx, dy = xx + 0.5 - cx, yy + 0.5 - cy
        rx, ry = ca * dx + sa * dy, -sa * dx + ca * dy
        mask = (rx / ax) ** 2 + (ry / ay) ** 2 <= 1.0
        frac = float(mask.mean())
        if 0.12 <= frac <= 0.40:
            return np.asarray(mask)
    # fall back to a band along one edge with the right area
    mask = np.zeros((height, width), dtype=bool)
    mask[:, : max(1, round(0.25 * width))] = True
    return mask


def occlude(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Paint an opaque shaded blob over part of the image (see module docstring)."""
    h, w = image.shape[:2]
    mask = occlusion_mask(h, w, rng)
    if rng.random() < 0.5:  # skin tone
        base = np.array([rng.uniform(150, 230), rng.uniform(100, 170), rng.uniform(80, 140)])
    else:  # dark sleeve / object
        base = np.full(3, rng.uniform(15, 70)) + rng.uniform(-10, 10, size=3)
    yy, xx = np.mgrid[0:h, 0:w]
    g = rng.uniform(-1, 1, size=2)
    shade = 1.0 + 0.25 * (g[0] * (xx / max(w - 1, 1) - 0.5) + g[1] * (yy / max(h - 1, 1) - 0.5))
    colour = np.clip(base[None, None, :] * shade[..., None], 0, 255)
    out = image.copy()
    out[mask] = colour[mask].astype(np.uint8)
    return out


# --------------------------------------------------------------------------- irrelevant


def random_forward(
    forward: np.ndarray,
    rng: np.random.Generator,
    *,
    min_angle_deg: float = 35.0,
    max_angle_deg: float = 150.0,
) -> np.ndarray:
    """A unit vector at a random angle in [min, max] degrees from ``forward``."""
    f = np.asarray(forward, dtype=float)
    f = f / np.linalg.norm(f)
    helper = _UP if abs(float(f @ _UP)) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(f, helper)
    a /= np.linalg.norm(a)
    b = np.cross(f, a)
    theta = math.radians(rng.uniform(min_angle_deg, max_angle_deg))
    phi = rng.uniform(0.0, 2.0 * math.pi)
    d = math.cos(theta) * f + math.sin(theta) * (math.cos(phi) * a + math.sin(phi) * b)
    return np.asarray(d / np.linalg.norm(d))


def irrelevant_frame(
    forward: np.ndarray, rng: np.random.Generator, render: Renderer
) -> tuple[np.ndarray, np.ndarray]:
    """Render the view from a random camera orientation; returns (image, forward used)."""
    d = random_forward(forward, rng)
    return render(d), d


# --------------------------------------------------------------------------- blur


def camera_axes(forward: np.ndarray, roll_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Image right and image up unit vectors (world frame) of a camera looking along ``forward``.

    Roll turns the image clockwise as seen by the camera for positive angles.
    """
    f = np.asarray(forward, dtype=float)
    f = f / np.linalg.norm(f)
    helper = _UP if abs(float(f @ _UP)) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(f, helper)
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    r = math.radians(roll_deg)
    c, s = math.cos(r), math.sin(r)
    return c * right - s * up, s * right + c * up


def image_motion(
    velocity: np.ndarray,
    forward: np.ndarray,
    roll_deg: float,
    *,
    distance: float,
    image_size: int,
    fovy_deg: float,
    fps: float,
    exposure_frames: float = 1.0,
) -> tuple[float, float]:
    """Apparent motion (dx, dy) in pixels (x right, y down) of the scene during one exposure."""
    right, up = camera_axes(forward, roll_deg)
    focal = 0.5 * image_size / math.tan(math.radians(fovy_deg) / 2.0)
    scale = focal / max(distance, 1e-3) * exposure_frames / fps
    v = np.asarray(velocity, dtype=float)
    # a static scene moves opposite to the camera: camera right → image content left
    return -float(v @ right) * scale, float(v @ up) * scale


def motion_blur_kernel(dx: float, dy: float) -> np.ndarray:
    """A normalised line kernel of length hypot(dx, dy) pixels along (dx, dy)."""
    length = max(2.0, math.hypot(dx, dy))
    k = math.ceil(length) | 1
    kernel = np.zeros((k, k), dtype=np.float32)
    c = (k - 1) / 2.0
    ux, uy = (dx / length, dy / length) if math.hypot(dx, dy) > 1e-9 else (1.0, 0.0)
    n = max(2 * k, 8)
    for i in range(n):
        a = (i / (n - 1) - 0.5) * length
        x, y = c + a * ux, c + a * uy
        xi, yi = round(x), round(y)
        if 0 <= xi < k and 0 <= yi < k:
            kernel[yi, xi] += 1.0
    return np.asarray(kernel / kernel.sum())


def motion_blur(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    motion_px: tuple[float, float] | None = None,
    min_length_frac: float = 0.03,
    max_length_frac: float = 0.12,
) -> np.ndarray:
    """Blur along the image-space motion; random direction/length when the motion is small."""
    w = image.shape[1]
    lo, hi = max(3.0, min_length_frac * w), max(4.0, max_length_frac * w)
    if motion_px is not None and math.hypot(*motion_px) >= lo:
        dx, dy = motion_px
        length = min(hi, math.hypot(dx, dy))
        scale = length / math.hypot(dx, dy)
        dx, dy = dx * scale, dy * scale
    else:
        length = rng.uniform(lo, hi)
        ang = rng.uniform(0.0, math.pi)
        dx, dy = length * math.cos(ang), length * math.sin(ang)
    kernel = motion_blur_kernel(dx, dy)
    out = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)
    return np.asarray(out, dtype=np.uint8)


# --------------------------------------------------------------------------- illumination


def change_illumination(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Global gain (clearly darker or brighter), gamma and colour cast, in image space."""
    gain = rng.uniform(0.35, 0.7) if rng.random() < 0.5 else rng.uniform(1.4, 2.0)
    gamma = rng.uniform(0.7, 1.4)
    cast = 1.0 + rng.uniform(-0.1, 0.1, size=3)
    x = image.astype(np.float32) / 255.0
    x = np.power(x, gamma) * gain * cast[None, None, :].astype(np.float32)
    return np.asarray(np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8))


# --------------------------------------------------------------------------- applying


@dataclass(frozen=True)
class FrameContext:
    """What an artifact may need besides the image: camera state and a re-renderer."""

    forward: np.ndarray
    velocity: np.ndarray
    roll_deg: float
    distance: float
    fps: float
    fovy_deg: float
    render: Renderer | None = None


def apply_artifact(
    kind: str, image: np.ndarray, rng: np.random.Generator, ctx: FrameContext
) -> np.ndarray:
    """Return ``image`` with artifact ``kind`` applied (``"none"`` returns it unchanged)."""
    if kind == NONE:
        return image
    if kind == "occlusion":
        return occlude(image, rng)
    if kind == "illumination":
        return change_illumination(image, rng)
    if kind == "blur":
        motion = image_motion(
            ctx.velocity,
            ctx.forward,
            ctx.roll_deg,
            distance=ctx.distance,
            image_size=int(image.shape[1]),
            fovy_deg=ctx.fovy_deg,
            fps=ctx.fps,
            exposure_frames=2.0,
        )
        return motion_blur(image, rng, motion_px=motion)
    if kind == "irrelevant":
        if ctx.render is None:
            raise ValueError("the irrelevant-frame artifact needs a renderer")
        img, _ = irrelevant_frame(ctx.forward, rng, ctx.render)
        return img
    raise ValueError(f"unknown artifact {kind!r}; known: {ALL_LABELS}")
