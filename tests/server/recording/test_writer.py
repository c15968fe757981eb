"""The writer never blocks its callers: a full queue drops and counts; a bad item is
skipped, not fatal; poses become proper rotations."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from server.recording.channels import forearm_rotation, quat_from_matrix, wrist_rotation
from server.recording.reader import messages, summary
from server.recording.writer import McapWriter
from tests.server._fakes import make_snapshot


def _rotate(q: tuple[float, ...], v: tuple[float, float, float]) -> np.ndarray:
    x, y, z, w = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ np.asarray(v)


def test_a_full_queue_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    w = McapWriter(tmp_path / "q.mcap", max_queue=3)
    # The writer thread is not running yet: nothing takes items off the queue.
    assert [w.tick(make_snapshot(i)) for i in range(5)] == [True, True, True, False, False]
    assert w.stats.dropped == 2
    w.start()
    st = w.close()
    assert st.dropped == 2 and st.ticks == 3
    ticks = [m.decoded["tick"] for m in messages(w.path, topics={"/arm"})]
    assert ticks == [0, 1, 2]


def test_a_bad_item_is_skipped_and_the_rest_written(tmp_path: Path) -> None:
    w = McapWriter(tmp_path / "b.mcap")
    w.start()
    w.event("/input", {"type": "keydown", "key": "left", "source": "x", "message": {}})
    w.event("/input", {"type": "keydown", "key": float("nan"), "source": "x", "message": {}})
    w.event("/input", {"type": "keyup", "key": "left", "source": "x", "message": {}})
    st = w.close()
    assert st.bad_items == 1 and st.error is None
    assert [m.decoded["type"] for m in messages(w.path, topics={"/input"})] == ["keydown", "keyup"]
    assert summary(w.path)["complete"] is True


def test_pose_quaternions() -> None:
    q = forearm_rotation((0.0, 1.0, 0.0), 0.0)  # looking along +y, z up
    assert np.allclose(_rotate(q, (1, 0, 0)), (0, 1, 0))
    assert np.allclose(_rotate(q, (0, 0, 1)), (0, 0, 1))
    rolled = forearm_rotation((0.0, 1.0, 0.0), 90.0)
    assert np.allclose(_rotate(rolled, (1, 0, 0)), (0, 1, 0))  # roll keeps the axis
    assert not np.allclose(_rotate(rolled, (0, 0, 1)), (0, 0, 1))
    assert np.allclose(_rotate(wrist_rotation(90.0), (0, 1, 0)), (0, 0, 1))
    optical = quat_from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    assert np.allclose(_rotate(optical, (0, 0, 1)), (1, 0, 0))  # camera z = forward
    assert math.isclose(sum(c * c for c in optical), 1.0)
