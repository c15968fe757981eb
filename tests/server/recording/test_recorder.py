"""ConsoleRecording never claims to record what it does not: a disk that fills mid-session
ends the claim, says why, and the session is told; a folder it cannot write to is found
by a test write (permission bits say nothing to root)."""

from __future__ import annotations

import errno
import io
import threading
from pathlib import Path
from typing import Any

from server.recording.recorder import ConsoleRecording
from tests.server._fakes import make_snapshot


class FillingDisk(io.RawIOBase):
    """A file whose writes fail with ENOSPC once ``full`` is set, as on a disk that fills."""

    def __init__(self) -> None:
        self.full = threading.Event()
        self.buf = io.BytesIO()

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        if self.full.is_set():
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.buf.write(b)

    def seek(self, *args: Any) -> int:
        return self.buf.seek(*args)

    def tell(self) -> int:
        return self.buf.tell()

    def flush(self) -> None:
        pass


def test_a_disk_that_fills_mid_session_ends_the_claim_and_tells_the_session(
    tmp_path: Path,
) -> None:
    disk = FillingDisk()
    notes: list[tuple[int | None, dict[str, Any]]] = []
    told = threading.Event()

    def note(sid: int | None, data: dict[str, Any]) -> None:
        notes.append((sid, data))
        told.set()

    flushed = threading.Event()
    rec = ConsoleRecording(
        tmp_path / "rec",
        note=note,
        opener=lambda path: disk,
        flush_s=0.01,
        on_flush=lambda stats: flushed.set(),
    )
    rec.on_study_event(3, "start", 0.0, {})
    try:
        st = rec.state()
        assert st["recording"] is True and st["session_id"] == 3 and st["error"] is None
        assert rec.problem() is None
        rec.on_tick(make_snapshot(0))
        assert flushed.wait(10)  # written while there was room
        disk.full.set()
        for i in range(1, 4):
            rec.on_tick(make_snapshot(i))
        assert told.wait(10)
        st = rec.state()
        assert st["recording"] is False and st["file"] is None
        assert "No space left on device" in st["error"]
        assert rec.problem() == st["error"]
        [(sid, data)] = notes
        assert sid == 3 and data["state"] == "failed"
        assert data["file"].startswith("session-3-") and "No space left" in data["reason"]
    finally:
        rec.close()


def test_a_folder_that_cannot_hold_files_is_a_problem_before_anything_starts(
    tmp_path: Path,
) -> None:
    (tmp_path / "rec").write_text("a file where the folder should be")  # root cannot either
    notes: list[dict[str, Any]] = []
    rec = ConsoleRecording(tmp_path / "rec", note=lambda sid, data: notes.append(data))
    problem = rec.problem()
    assert problem is not None and "cannot be written" in problem
    rec.on_study_event(4, "start", 0.0, {})
    assert rec.state()["recording"] is False
    assert [n["state"] for n in notes] == ["not_recorded"]
    ok = ConsoleRecording(tmp_path / "fine")
    assert ok.problem() is None and list((tmp_path / "fine").iterdir()) == []  # no litter
