import json

import pytest
from pydantic import ValidationError

from server.wire import protocol as p


def _telemetry(**over: object) -> dict[str, object]:
    msg: dict[str, object] = {
        "type": "telemetry",
        "seq": 3,
        "tick": 7,
        "t": 12.5,
        "frame_id": 7,
        "frame_t": 12.49,
        "frame_age_s": 0.01,
        "class_names": ["a", "b"],
        "probs": [0.25, 0.75],
        "target": 1,
        "target_name": "b",
        "entropy": 0.56,
        "mutual_info": 0.1,
        "data_uncertainty": 0.2,
        "p_calibrated": 0.8,
        "model": "bmlp",
        "threshold": 0.5,
        "mode": "shared",
        "autonomy": {"state": "active", "suspended_until": None, "reason": None},
        "wrist": {"commanded_deg": 45.0, "sent_deg": 45.0, "actual_deg": 30.0},
        "gripper": {"commanded_closed": False, "actual_closed": False},
        "latency_ms": {"read": 1.0, "infer": 5.0},
        "overruns": 0,
        "faults": [],
        "devices_healthy": True,
        "reach": {
            "active": True,
            "target": 1,
            "target_name": "b",
            "run_position": None,
            "run_length": None,
        },
    }
    msg.update(over)
    return msg


def test_telemetry_round_trips_through_json() -> None:
    m = p.TelemetryMessage.model_validate(_telemetry())
    again = p.TelemetryMessage.model_validate_json(m.model_dump_json())
    assert again == m
    assert json.loads(m.model_dump_json())["autonomy"]["state"] == "active"


@pytest.mark.parametrize(
    "over",
    [
        {"mode": "auto"},
        {"autonomy": {"state": "sleeping", "suspended_until": None, "reason": None}},
        {"unexpected": 1},
        {"type": "hello"},
    ],
)
def test_telemetry_rejects_bad_fields(over: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        p.TelemetryMessage.model_validate(_telemetry(**over))


@pytest.mark.parametrize(
    ("text", "cls"),
    [
        ('{"type": "keydown", "key": "left"}', p.KeyDown),
        ('{"type": "keyup", "key": "space"}', p.KeyUp),
        ('{"type": "heartbeat"}', p.Heartbeat),
        ('{"type": "release_all"}', p.ReleaseAll),
        ('{"type": "select_target", "target": 2}', p.SelectTarget),
        ('{"type": "scripted_run"}', p.ScriptedRun),
        ('{"type": "scripted_run", "targets": [0, 1]}', p.ScriptedRun),
        ('{"type": "stop_run"}', p.StopRun),
    ],
)
def test_parse_control_picks_the_right_model(text: str, cls: type) -> None:
    assert isinstance(p.parse_control(text), cls)


@pytest.mark.parametrize(
    "text",
    [
        '{"type": "keydown", "key": "up"}',
        '{"type": "keydown"}',
        '{"type": "select_target", "target": -1}',
        '{"type": "scripted_run", "count": 0}',
        '{"type": "fly"}',
        "not json",
    ],
)
def test_parse_control_rejects_invalid(text: str) -> None:
    with pytest.raises(ValidationError):
        p.parse_control(text)


def test_settings_validation() -> None:
    s = p.Settings(threshold=0.5, mode="shared", suspend_s=3.0, model="bmlp")
    assert s.threshold == 0.5
    for bad in ({"threshold": 1.5}, {"threshold": -0.1}, {"suspend_s": -1}, {"model": "mlp"}):
        with pytest.raises(ValidationError):
            p.Settings.model_validate({**s.model_dump(), **bad})
    with pytest.raises(ValidationError):
        p.SettingsUpdate.model_validate({"threshold": 2})
    assert p.SettingsUpdate.model_validate({}).model_dump(exclude_none=True) == {}


def test_every_referenced_model_is_exported() -> None:
    exported = set(p.WIRE_MODELS)
    for members in p.WIRE_UNIONS.values():
        assert set(members) <= exported
