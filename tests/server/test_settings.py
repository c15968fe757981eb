import json
from pathlib import Path

import pytest

from core.errors import UserError
from server.settings import ConsoleConfig, load_config


def test_defaults_bind_localhost() -> None:
    c = load_config()
    assert c.host == "127.0.0.1" and c.port == 8000 and c.devices.kind == "sim"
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
        'port = 9001\nthreshold = 0.7\nmode = "manual"\n[devices.maestro]\nport = "/dev/ttyACM3"\n'
    )
    monkeypatch.setenv("GRASP_THRESHOLD", "0.8")
    c = load_config(f, {"mode": "shared", "port": None})
    assert c.port == 9001  # file (flag None = not given)
    assert c.threshold == 0.8  # env beats file
    assert c.mode == "shared"  # flag beats file
    assert c.devices.maestro.port == "/dev/ttyACM3"


def test_json_config(tmp_path: Path) -> None:
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"devices": {"kind": "real", "camera": {"source": "video.mp4"}}}))
    c = load_config(f)
    assert c.devices.kind == "real" and c.devices.camera.source == "video.mp4"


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


def _toml_keys(text: str) -> set[str]:
    """Keys of the first ```toml block: top-level names and [table] names."""
    block = text.split("```toml", 1)[1].split("```", 1)[0]
    keys: set[str] = set()
    for line in block.splitlines():
        line = line.strip()
        if line.startswith("["):
            keys.add(line.strip("[]").split("]")[0])
        elif "=" in line and not line.startswith("#"):
            keys.add(line.split("=", 1)[0].strip())
    return keys


def test_every_setting_is_described_and_documented() -> None:
    from server.control.devices import DevicesConfig

    doc = (Path(__file__).resolve().parents[2] / "docs" / "console.md").read_text()
    keys = _toml_keys(doc)
    for name, field in ConsoleConfig.model_fields.items():
        assert field.description, f"ConsoleConfig.{name} has no description"
        assert name in keys, f"docs/console.md does not show {name}"
    for name, field in DevicesConfig.model_fields.items():
        assert field.description, f"DevicesConfig.{name} has no description"
        assert name in keys or f"devices.{name}" in keys, f"docs/console.md lacks devices.{name}"


def test_devices_flag_merges_with_the_files_device_tables(tmp_path: Path) -> None:
    f = tmp_path / "arm.toml"
    f.write_text('[devices]\nkind = "sim"\n[devices.maestro]\nport = "/dev/ttyACM5"\n')
    c = load_config(f, {"devices": "real"})
    assert c.devices.kind == "real" and c.devices.maestro.port == "/dev/ttyACM5"
