"""One definition of each setting's range: the console configuration, the settings API
and the wrist control unit accept and refuse exactly the same values."""

from __future__ import annotations

from typing import get_args

import pytest
from pydantic import ValidationError

from core.errors import UserError
from models.catalog import BAYESIAN_KINDS
from models.inference.heads import HEAD_KINDS
from server.control.wrist import WristConfig, WristConfigError
from server.settings import load_config
from server.wire.protocol import Settings, SettingsUpdate
from server.wire.vocabulary import (
    DWELL_FRAMES,
    HEARTBEAT_TIMEOUT_S,
    HYSTERESIS,
    MANUAL_RATE_DEG_S,
    MODEL_NAMES,
    SUSPEND_S,
    THRESHOLD,
    Limit,
    ModelName,
)

BASE = {"threshold": 0.5, "mode": "shared", "suspend_s": 3.0, "model": "bmlp"}

CASES: list[tuple[str, Limit, bool]] = [
    # (setting, limit, part of the operator's wire settings)
    ("threshold", THRESHOLD, True),
    ("suspend_s", SUSPEND_S, True),
    ("hysteresis", HYSTERESIS, True),
    ("dwell_frames", DWELL_FRAMES, True),
    ("manual_rate_deg_s", MANUAL_RATE_DEG_S, False),
    ("heartbeat_timeout_s", HEARTBEAT_TIMEOUT_S, False),
]


def _values(limit: Limit) -> tuple[list[float], list[float]]:
    """(inside, outside) probe values at both ends of the range."""
    step = 1 if limit is DWELL_FRAMES else 1e-6
    inside = [limit.hi] + ([] if limit.lo_open else [limit.lo])
    outside = [limit.hi + step, limit.lo if limit.lo_open else limit.lo - step]
    if limit is DWELL_FRAMES:
        inside, outside = [int(v) for v in inside], [int(v) for v in outside]
    return inside, outside


def _accepts_config(name: str, v: float) -> bool:
    try:
        load_config(overrides={name: v})
    except UserError:
        return False
    return True


def _accepts_wrist(name: str, v: float) -> bool:
    try:
        WristConfig(**{name: v}).validate()  # type: ignore[arg-type]
    except WristConfigError:
        return False
    return True


def _accepts_wire(name: str, v: float) -> bool:
    ok = True
    for model, data in ((Settings, {**BASE, name: v}), (SettingsUpdate, {name: v})):
        try:
            model.model_validate(data)
        except ValidationError:
            ok = False
    return ok


@pytest.mark.parametrize(("name", "limit", "wire"), CASES, ids=[c[0] for c in CASES])
def test_every_layer_uses_the_same_range(name: str, limit: Limit, wire: bool) -> None:
    inside, outside = _values(limit)
    for v in inside:
        assert _accepts_config(name, v), (name, v)
        assert _accepts_wrist(name, v), (name, v)
        if wire:
            assert _accepts_wire(name, v), (name, v)
    for v in outside:
        assert not _accepts_config(name, v), (name, v)
        assert not _accepts_wrist(name, v), (name, v)
        if wire:
            assert not _accepts_wire(name, v), (name, v)


def test_limit_messages_name_the_range() -> None:
    assert THRESHOLD.message(1.5) == "θ must be between 0 and 1, got 1.5"
    assert SUSPEND_S.message(100) == "override hold must be between 0 and 60 s, got 100 s"
    assert "above 0 and at most 720 deg/s" in MANUAL_RATE_DEG_S.message(0)
    with pytest.raises(WristConfigError, match="θ must be between 0 and 1"):
        WristConfig(threshold=2.0).validate()
    with pytest.raises(WristConfigError, match="class 3: grasp angle must be between -90"):
        WristConfig(grasp_angles={3: 95.0}).validate()


def test_model_names_come_from_the_head_registry() -> None:
    assert set(get_args(ModelName)) == set(MODEL_NAMES) == set(BAYESIAN_KINDS)
    assert set(MODEL_NAMES) <= set(HEAD_KINDS)
