import json
from pathlib import Path

import pytest

from core.errors import UserError
from server.settings import ConsoleConfig, load_config


def test_defaults_bind_localhost() -> None:
    c = load_config()
    assert c.host == "127.0.0.1" and c.port == 8000 and c.devices == "sim"
    assert c.wire_settings().model_dump() == {
        "threshold": 0.5,
        "mode": "shared",
        "suspend_s": 3.0,
        "model": "bmlp",
        "hysteresis": 0.0,
        "dwell_frames": 1,
    }


def test_priority_flags_over_env_over_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "c.toml"
    f.write_text(
        'port = 9001\nthreshold = 0.7\nmode = "manual"\n[maestro]\nport = "/dev/ttyACM3"\n'
    )
    monkeypatch.setenv("GRASP_THRESHOLD", "0.8")
    c = load_config(f, {"mode": "shared", "port": None})
    assert c.port == 9001  # file (flag None = not given)
    assert c.threshold == 0.8  # env beats file
    assert c.mode == "shared"  # flag beats file
    assert c.maestro.port == "/dev/ttyACM3"


def test_json_config(tmp_path: Path) -> None:
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"devices": "real", "camera": {"source": "video.mp4"}}))
    c = load_config(f)
    assert c.devices == "real" and c.camera.source == "video.mp4"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("port = [", "not valid TOML/JSON"),
        ("colour = 1", "unknown setting"),
        ("threshold = 2.0", "invalid setting threshold"),
    ],
)
def test_bad_files_are_user_errors(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(UserError, match=match):
        load_config(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        load_config(tmp_path / "none.toml")


def test_config_is_frozen() -> None:
    c = ConsoleConfig()
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen-instance error
        c.port = 1  # type: ignore[misc]
