import numpy as np
import pytest

from core.jpeg import JpegError, decode_jpeg, encode_jpeg


def test_round_trip_keeps_rgb_order() -> None:
    rgb = np.zeros((16, 24, 3), np.uint8)
    rgb[..., 0] = 200  # red
    data = encode_jpeg(rgb, quality=90)
    back = decode_jpeg(data)
    assert back.shape == (16, 24, 3) and back.dtype == np.uint8
    assert back[..., 0].mean() > 150 and back[..., 2].mean() < 50
    assert np.array_equal(decode_jpeg(np.frombuffer(data, np.uint8)), back)


def test_both_directions_fail_with_one_error_type() -> None:
    with pytest.raises(JpegError, match="corrupt"):
        decode_jpeg(b"not a jpeg")
    with pytest.raises(JpegError, match="shape"):
        encode_jpeg(np.zeros((4, 4, 7), np.uint8))
    assert issubclass(JpegError, ValueError)
