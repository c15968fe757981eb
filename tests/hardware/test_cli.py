from collections.abc import Iterator
from pathlib import Path

import pytest

from grasp.cli import build_parser, main
from tests.hardware.pty_maestro import PEER_ANSWER_S, PtyMaestro


@pytest.fixture
def peer(tmp_path: Path) -> Iterator[PtyMaestro]:
    p = PtyMaestro(tmp_path / "ttyMaestro")
    yield p
    p.unplug()


def servo(peer: PtyMaestro, *args: str) -> int:
    """``grasp servo ARGS`` on the peer's port, waiting as long for its answers."""
    return main(["servo", *args, "--port", peer.port, "--timeout", str(PEER_ANSWER_S)])


def test_servo_set_sends_bytes_and_reports_clamp(peer: PtyMaestro, capsys) -> None:  # type: ignore[no-untyped-def]
    assert servo(peer, "set", "--channel", "2", "--us", "1500") == 0
    peer.wait_commands(1)
    assert bytes(peer.received[:4]) == bytes([0x84, 0x02, 0x70, 0x2E])
    assert "1500 us" in capsys.readouterr().out
    assert servo(peer, "set", "--channel", "2", "--us", "2600") == 0
    assert "2000 us (clamped from 2600)" in capsys.readouterr().out


def test_servo_get_prints_microseconds(peer: PtyMaestro, capsys) -> None:  # type: ignore[no-untyped-def]
    peer.targets[3] = 1234 * 4 + 1
    assert servo(peer, "get", "--channel", "3") == 0
    assert capsys.readouterr().out.strip() == "1234.25"


def test_servo_errors_names_bits(peer: PtyMaestro, capsys) -> None:  # type: ignore[no-untyped-def]
    assert servo(peer, "errors") == 0
    assert "no errors" in capsys.readouterr().out
    peer.error_bits = 1 << 4
    assert servo(peer, "errors") == 1
    assert "0x0010 serial_protocol_error" in capsys.readouterr().out


def test_missing_port_is_a_one_line_user_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    port = str(tmp_path / "ttyNone")
    assert main(["servo", "get", "--port", port, "--channel", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not found" in err and err.count("\n") == 1


def test_bad_limits_and_channel_are_user_errors(peer: PtyMaestro, capsys) -> None:  # type: ignore[no-untyped-def]
    argv = ["servo", "set", "--port", peer.port, "--channel", "0", "--us", "1500"]
    assert main([*argv, "--min-us", "2100"]) == 2
    assert servo(peer, "get", "--channel", "40") == 2
    assert capsys.readouterr().err.count("error:") == 2


def test_help_has_examples() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    servo = sub.choices["servo"]  # type: ignore[index]
    assert "examples:" in servo.format_help()
    inner = next(a for a in servo._actions if a.dest == "servo_command")
    for name in ("set", "get", "errors"):
        assert "examples:" in inner.choices[name].format_help()  # type: ignore[index]
