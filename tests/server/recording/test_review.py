"""The recording review's marks are the session's marks after undo: what the session
detail counts, with the undone ones apart (``server/recording/review.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.recording.review import live_study_events
from server.study.schemas import ParticipantCreate
from tests.web.study_app import StudyServed, study_served


def ev(t: float, what: str, **data: Any) -> dict[str, Any]:
    return {"t": t, "kind": what, "session_t": t, "data": data}


def test_an_undo_cancels_the_newest_mark_or_counting_error() -> None:
    events = [ev(0, "start")]
    events += [ev(1 + i, "mark", step=i) for i in range(3)]
    events += [ev(4.5, "counting_error", note="")]
    events += [ev(5, "undo", undoes=5, kind="counting_error")]
    events += [ev(6, "undo", undoes=3, kind="mark")]  # the third mark
    events += [ev(7 + i, "mark", step=2 + i) for i in range(4)]
    events += [ev(12, "counting_error", note="85"), ev(13, "stop")]
    marks, undone, errors = live_study_events(events)
    assert [m["t"] for m in marks] == [1, 2, 7, 8, 9, 10]
    assert [(m["t"], m["undone_t"]) for m in undone] == [(3, 6)]
    assert [e["t"] for e in errors] == [12]


def test_an_undo_of_an_earlier_files_mark_cancels_nothing_here() -> None:
    # a resumed session's second file: the undo targets a mark made before the crash
    marks, undone, errors = live_study_events(
        [ev(0, "resume", marks=2), ev(1, "undo", undoes=4, kind="mark"), ev(2, "mark")]
    )
    assert [m["t"] for m in marks] == [2] and undone == [] and errors == []


@pytest.fixture()
def served(tmp_path: Path) -> Iterator[StudyServed]:
    with study_served(tmp_path, tmp_path / "console.db", recordings_dir=tmp_path / "rec") as s:
        yield s


def test_the_timeline_of_a_session_with_an_undone_mark(served: StudyServed) -> None:
    """Enter ×3, U, Enter ×4, S: six marks, as the session detail says, one undone."""
    study = served.study
    sid = study.start_next(study.create_participant(ParticipantCreate(code="P01")).id).id
    for _ in range(3):
        study.mark(sid)
    study.undo(sid)
    for _ in range(4):
        study.mark(sid)
    study.counting_error(sid)
    study.stop(sid)
    study.flush()
    api = served.api()
    detail = api.get(f"/api/sessions/{sid}").json()
    tl = api.get(f"/api/sessions/{sid}/recordings/0/timeline").json()
    assert len(detail["splits"]) == 6
    assert [m["kind"] for m in tl["marks"]] == ["mark"] * 6
    assert [m["session_t"] for m in tl["marks"]] == pytest.approx(
        [s["t"] for s in detail["splits"]]
    )
    assert len(tl["undone_marks"]) == 1
    assert tl["undone_marks"][0]["undone_t"] >= tl["undone_marks"][0]["t"]
    assert len(tl["counting_errors"]) == 1
