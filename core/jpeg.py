"""JPEG encoding and decoding of RGB uint8 images (camera frames on the wire, dataset
shards on disk), with one error type for both directions."""

from __future__ import annotations

import cv2
import numpy as np


class JpegError(ValueError):
    """An image could not be encoded, or bytes could not be decoded, as JPEG."""


def encode_jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an RGB uint8 image (H×W×3) at ``quality`` (1..100)."""
    try:
        ok, buf = cv2.imencode(
            ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        )
    except cv2.error as e:
        raise JpegError(f"cannot JPEG-encode an image of shape {np.shape(rgb)}: {e}") from None
    if not ok:
        raise JpegError(f"cannot JPEG-encode an image of shape {np.shape(rgb)}")
    return bytes(buf.tobytes())


def decode_jpeg(data: np.ndarray | bytes) -> np.ndarray:
    """The RGB uint8 image in JPEG ``data`` (bytes or a uint8 array)."""
    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes) else data
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise JpegError("corrupt JPEG data")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
