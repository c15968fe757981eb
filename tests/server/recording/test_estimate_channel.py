"""The /estimate channel keeps the density gate, and reads recordings made before it."""

from __future__ import annotations

import math

from server.recording.channels import estimate_from_message

OLD = {
    "probs": [0.7, 0.1, 0.1, 0.1],
    "target": 0,
    "target_name": "bottle",
    "entropy": 0.9,
    "mutual_info": 0.01,
    "data_uncertainty": 0.02,
    "p_calibrated": 0.6,
    "model": "bmlp",
    "frame_id": 3,
    "trial": 1,
    "trial_step": 2,
}


def test_a_recording_made_before_the_gate_reads_as_within_it() -> None:
    est = estimate_from_message(dict(OLD))
    assert est.in_distribution is True and math.isnan(est.feature_distance)


def test_the_gate_is_read_back() -> None:
    est = estimate_from_message({**OLD, "feature_distance": 4.5, "in_distribution": False})
    assert est.in_distribution is False and est.feature_distance == 4.5
    est = estimate_from_message({**OLD, "feature_distance": None, "in_distribution": True})
    assert est.in_distribution is True and math.isnan(est.feature_distance)
