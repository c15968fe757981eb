"""``grasp recording`` and ``grasp replay`` at the command line: output and clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from grasp.cli import main
from server.recording.writer import McapWriter
from tests.server._fakes import make_snapshot


def _file(tmp_path: Path) -> Path:
    w = McapWriter(tmp_path / "r.mcap")
    w.start()
    for i in range(5):
        w.tick(make_snapshot(i))
    w.close()
    return w.path


def test_info_and_repair_of_a_complete_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _file(tmp_path)
    assert main(["recording", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/camera" in out and "foxglove.CompressedImage" in out and "NOT closed" not in out
    assert main(["recording", "repair", str(path)]) == 0
    assert "nothing to repair" in capsys.readouterr().out
    assert not (tmp_path / "r.mcap.broken").exists()


def test_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["recording", "info", str(tmp_path / "none.mcap")]) == 2
    assert "no recording at" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["recording", "info", str(junk)]) == 2
    assert "is not an MCAP recording" in capsys.readouterr().err
    path = _file(tmp_path)
    assert main(["replay", str(path)]) == 2
    assert "--run models/checkpoints/bgru" in capsys.readouterr().err
    assert main(["replay", str(path), "--serve", "--run", "x"]) == 2
    assert "leave out --run" in capsys.readouterr().err
