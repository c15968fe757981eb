"""The recording routes over a real server: download, timeline, frames, and clear
errors for what is not there (or not theirs to read)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from server.study.schemas import ParticipantCreate
from tests.web.study_app import StudyServed, record_session, study_served


@pytest.fixture()
def served(tmp_path: Path) -> Iterator[StudyServed]:
    with study_served(tmp_path, tmp_path / "console.db", recordings_dir=tmp_path / "rec") as s:
        yield s


def test_download_timeline_and_frames(served: StudyServed, tmp_path: Path) -> None:
    sid = record_session(served)
    api = served.api("otto")  # observers read
    name = api.get(f"/api/sessions/{sid}").json()["recordings"][0]
    r = api.get(f"/api/sessions/{sid}/recordings/0")
    assert r.status_code == 200
    assert r.content == (tmp_path / "rec" / name).read_bytes()
    assert name in r.headers["content-disposition"]

    tl = api.get(f"/api/sessions/{sid}/recordings/0/timeline").json()
    assert tl["file"] == name and tl["complete"] is True
    assert len(tl["frames"]) > 20 and len(tl["estimate"]["t"]) == len(tl["frames"])
    assert [k["type"] for k in tl["keys"]] == ["keydown", "keyup"]
    assert [m["kind"] for m in tl["marks"]] == ["mark"]
    assert tl["marks"][0]["t"] > tl["keys"][0]["t"] >= 0
    assert len(tl["wrist"]["t"]) >= len(tl["frames"])

    first = api.get(f"/api/sessions/{sid}/recordings/0/frame", params={"t": 0})
    last = api.get(f"/api/sessions/{sid}/recordings/0/frame", params={"t": tl["duration_s"]})
    assert first.headers["content-type"] == "image/jpeg" and first.content[:2] == b"\xff\xd8"
    assert last.content[:2] == b"\xff\xd8" and last.content != first.content


def test_what_is_not_there_is_a_clear_404(served: StudyServed) -> None:
    sid = record_session(served)
    api = served.api()
    r = api.get(f"/api/sessions/{sid}/recordings/3")
    assert r.status_code == 404 and "has 1 recording" in r.json()["detail"]
    assert api.get("/api/sessions/999/recordings/0").status_code == 404
    p = served.study.create_participant(ParticipantCreate(code="P02"))
    other = served.study.participant(p.id).schedule[0].id
    r = api.get(f"/api/sessions/{other}/recordings/0")
    assert r.status_code == 404 and "0 recording(s)" in r.json()["detail"]
    assert api.get(f"/api/sessions/{sid}/recordings/0/frame", params={"t": -1}).status_code == 422
    # A name that points outside the recordings folder is not served.
    served.study.link_recording(sid, "../console.db")
    served.study.flush()
    r = api.get(f"/api/sessions/{sid}/recordings/1")
    assert r.status_code == 404 and "not on this server" in r.json()["detail"]


def test_recordings_need_a_login(served: StudyServed) -> None:
    sid = record_session(served)
    r = httpx.get(f"{served.url}/api/sessions/{sid}/recordings/0")
    assert r.status_code == 401


def test_the_record_toggle_records_free_runs(served: StudyServed, tmp_path: Path) -> None:
    observer, operator = served.api("otto"), served.api("olga")
    assert observer.get("/api/recording").json()["recording"] is False
    r = observer.put("/api/recording", json={"free_run": True})
    assert r.status_code == 403
    assert operator.put("/api/recording", json={"free_run": "yes"}).status_code == 422
    on = operator.put("/api/recording", json={"free_run": True}).json()
    assert on["recording"] is True and on["free_run"] is True and on["session_id"] is None
    assert on["file"].startswith("run-") and on["file"].endswith(".mcap")
    off = operator.put("/api/recording", json={"free_run": False}).json()
    assert off == {
        "available": True,
        "recording": False,
        "file": None,
        "session_id": None,
        "free_run": False,
        "dropped": 0,
        "error": None,
    }
    from server.recording.reader import is_complete

    assert is_complete(tmp_path / "rec" / on["file"])  # closed when the toggle went off
    toggles = served.auth.audit.entries(action="recording.toggle")
    assert [(e.username, e.detail) for e in toggles] == [
        ("olga", {"free_run": False}),
        ("olga", {"free_run": True}),
    ]


def test_a_server_without_recording_says_so(tmp_path: Path) -> None:
    with study_served(tmp_path, tmp_path / "console.db") as served:
        api = served.api("olga")
        got = api.get("/api/recording")
        assert got.status_code == 200 and got.json()["available"] is False
        r = api.put("/api/recording", json={"free_run": True})
        assert r.status_code == 409 and "does not record" in r.json()["detail"]


def _unrecordable_start(served: StudyServed, why: str) -> None:
    """What a clinician meets when the recordings cannot be written: health says so, a
    plain start is refused, an explicit start without recording works, is audited, and
    the session's record says it was not recorded."""
    clara = served.api("clara")
    h = clara.get("/api/health").json()
    assert h["status"] == "degraded"
    assert any(w.startswith("not recording: ") and why in w for w in h["warnings"])
    pid = served.study.create_participant(ParticipantCreate(code="P09")).id
    r = clara.post("/api/sessions", json={"participant_id": pid})
    assert r.status_code == 409
    assert "cannot be recorded" in r.json()["detail"] and "without_recording" in r.json()["detail"]
    assert served.study.running_session_id is None
    r = clara.post("/api/sessions", json={"participant_id": pid, "without_recording": True})
    assert r.status_code == 201
    sid = r.json()["id"]
    served.study.flush()
    [entry] = served.auth.audit.entries(action="session.start_unrecorded")
    assert entry.username == "clara" and entry.detail is not None
    assert entry.detail["session_id"] == sid and why in entry.detail["reason"]
    events = clara.get(f"/api/sessions/{sid}").json()["events"]
    notes = [e["data"] for e in events if e["kind"] == "recording"]
    assert notes and all(n["state"] == "not_recorded" for n in notes)
    assert any(n.get("by") == "clara" for n in notes)
    assert clara.get(f"/api/sessions/{sid}").json()["recordings"] == []


def test_a_recordings_path_that_is_no_folder_is_said_and_needs_an_explicit_start(
    tmp_path: Path,
) -> None:
    (tmp_path / "rec").write_text("not a folder")  # fails for root too
    with study_served(tmp_path, tmp_path / "console.db", recordings_dir=tmp_path / "rec") as s:
        _unrecordable_start(s, "cannot be written")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
def test_a_read_only_recordings_folder_is_said_and_needs_an_explicit_start(
    tmp_path: Path,
) -> None:
    folder = tmp_path / "rec"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with study_served(tmp_path, tmp_path / "console.db", recordings_dir=folder) as s:
            _unrecordable_start(s, "Permission denied")
    finally:
        folder.chmod(0o755)
