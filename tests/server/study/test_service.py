"""Sessions: start, marks, stop, counting errors, instructions, acknowledged ⇒ on disk,
recovery of a session left running, resume and redo."""

from __future__ import annotations

import pytest

from server.db.engine import Database, open_database
from server.study.protocol import participant_schedule, session_actions
from server.study.schemas import ParticipantCreate
from server.study.service import Conflict, NotFound, StudyService
from tests.server.study.conftest import FakeClock
from tests.server.study.conftest import events_on_disk as _events_on_disk


def test_participant_gets_its_schedule(service: StudyService) -> None:
    p = service.create_participant(ParticipantCreate(code="P01", seed=4))
    assert p.index == 0 and p.first_mode == "shared" and p.total == 24 and p.completed == 0
    plan = participant_schedule(0, 4)
    assert [s.permutation for s in p.schedule] == [list(x.permutation) for x in plan]
    assert [s.start_number for s in p.schedule] == [x.start_number for x in plan]
    q = service.create_participant(ParticipantCreate(code="P02"))
    assert q.index == 1 and q.first_mode == "manual"
    with pytest.raises(Conflict, match="exists"):
        service.create_participant(ParticipantCreate(code="P01"))
    with pytest.raises(NotFound):
        service.participant(99)
    assert [x.code for x in service.participants()] == ["P01", "P02"]


def test_session_marks_are_on_disk_when_acknowledged(
    service: StudyService, clock: FakeClock, db_url: str
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01", seed=1))
    s = service.start_next(p.id)
    assert s.status == "running" and s.ordinal == 0
    assert s.instruction is not None
    acts = session_actions(s.permutation)
    assert s.instruction.text == acts[0].instruction
    assert s.counting[:3] == [s.start_number, s.start_number - 2, s.start_number - 4]
    assert _events_on_disk(db_url, s.id) == [(0, "start", 0.0)]
    with pytest.raises(Conflict, match="running"):
        service.start_next(p.id)
    for i in range(6):
        clock.advance(3.0 + i)
        d = service.mark(s.id)
        # acknowledged ⇒ readable by another connection
        assert _events_on_disk(db_url, s.id)[-1][1] == "mark"
        assert d.marks == i + 1
        if i < 5:
            assert d.instruction is not None and d.instruction.text == acts[i + 1].instruction
    assert d.instruction is None
    assert [sp.split_s for sp in d.splits] == pytest.approx([3, 4, 5, 6, 7, 8])
    with pytest.raises(Conflict, match="all 6"):
        service.mark(s.id)
    service.counting_error(s.id, "skipped 83")
    clock.advance(1.0)
    done = service.stop(s.id)
    # The session's time is the sixth mark (33 s); Stop (1 s later) is kept beside it.
    assert done.status == "completed" and done.duration_s == pytest.approx(33.0)
    assert done.stop_s == pytest.approx(34.0)
    assert done.counting_errors == 1
    kinds = [k for _, k, _ in _events_on_disk(db_url, s.id)]
    assert kinds == ["start"] + ["mark"] * 6 + ["counting_error", "stop"]
    with pytest.raises(Conflict, match="completed"):
        service.mark(s.id)
    assert service.participant(p.id).completed == 1
    nxt = service.start_next(p.id)
    assert nxt.ordinal == 1


def test_telemetry_is_recorded_in_order_only_while_running(
    service: StudyService, clock: FakeClock, db_url: str
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01"))
    assert service.record("estimate", {"p": 0.1}) is False
    s = service.start_next(p.id)
    for i in range(50):
        clock.advance(0.01)
        assert service.record("wrist", {"i": i})
    service.mark(s.id)  # commits after the queued telemetry (one writer, FIFO)
    ev = _events_on_disk(db_url, s.id)
    assert [k for _, k, _ in ev] == ["start"] + ["wrist"] * 50 + ["mark"]
    assert [q for q, _, _ in ev] == list(range(52))
    ts = [t for _, _, t in ev]
    assert ts == sorted(ts)
    service.stop(s.id)
    assert service.record("wrist", {}) is False


def test_recover_resume_and_redo(db: Database, clock: FakeClock, db_url: str) -> None:
    svc = StudyService(db, clock=clock)
    p = svc.create_participant(ParticipantCreate(code="P01", seed=2))
    s = svc.start_next(p.id)
    clock.advance(5.0)
    svc.mark(s.id)
    clock.advance(2.0)
    svc.counting_error(s.id)
    svc.close()  # the "server" goes away without stopping the session

    db2 = open_database(db_url)
    svc2 = StudyService(db2, clock=clock)
    try:
        assert svc2.recovered == [s.id]
        d = svc2.session(s.id)
        assert d.status == "interrupted"
        assert [e.kind for e in d.events] == ["start", "mark", "counting_error", "interrupted"]
        clock.advance(1000.0)  # downtime is not counted
        r = svc2.resume(s.id)
        assert r.status == "running" and r.marks == 1
        assert r.instruction is not None and r.instruction.step == 1
        clock.advance(3.0)
        m = svc2.mark(s.id)
        assert m.splits[-1].split_s == pytest.approx(5.0)  # 2 s before the crash + 3 s after
        clock.advance(1.0)
        done = svc2.stop(s.id)
        # Two of six marks: incomplete, no session time, not in the results.
        assert done.status == "incomplete" and done.duration_s is None
        assert done.stop_s == pytest.approx(11.0)
        with pytest.raises(Conflict, match="interrupted"):
            svc2.resume(s.id)
        new = svc2.redo(s.id)
        assert new.status == "scheduled" and new.ordinal == s.ordinal and new.attempt == 1
        assert new.permutation == s.permutation and 80 <= new.start_number <= 100
        assert svc2.session(s.id).status == "redone"
        again = svc2.start_next(p.id)
        assert again.id == new.id
        assert svc2.participant(p.id).completed == 0
    finally:
        svc2.close()
        db2.close()


def test_a_second_store_without_recovery_leaves_the_running_session(
    service: StudyService, db_url: str
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01"))
    s = service.start_next(p.id)
    db2 = open_database(db_url)
    reader = StudyService(db2, recover=False)  # e.g. grasp study results beside a server
    try:
        assert reader.recovered == []
        assert reader.session(s.id).status == "running"
    finally:
        reader.close()
        db2.close()
    assert service.mark(s.id).marks == 1


def test_undo_cancels_the_newest_mark_or_counting_error_and_deletes_nothing(
    service: StudyService, clock: FakeClock, db_url: str
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01", seed=1))
    s = service.start_next(p.id)
    assert s.can_undo is False
    with pytest.raises(Conflict, match="no mark or counting error"):
        service.undo(s.id)
    clock.advance(2.0)
    service.mark(s.id)
    clock.advance(1.0)
    service.mark(s.id)  # a mistaken mark
    clock.advance(0.5)
    d = service.undo(s.id)
    assert d.marks == 1 and d.can_undo
    assert [sp.t for sp in d.splits] == pytest.approx([2.0])
    assert d.instruction is not None and d.instruction.step == 1
    clock.advance(1.5)
    service.counting_error(s.id, "said 85")
    d = service.undo(s.id)  # the counting error goes first: it is newer
    assert d.counting_errors == 0 and d.marks == 1 and d.counting_error_list == []
    d = service.undo(s.id)
    assert d.marks == 0 and d.splits == [] and not d.can_undo
    for _ in range(6):
        clock.advance(2.0)
        d = service.mark(s.id)
    assert [sp.split_s for sp in d.splits] == pytest.approx([7.0, 2, 2, 2, 2, 2])
    done = service.stop(s.id)
    assert done.status == "completed" and done.duration_s == pytest.approx(17.0)
    kinds = [k for _, k, _ in _events_on_disk(db_url, s.id)]
    assert kinds.count("mark") == 8 and kinds.count("undo") == 3
    assert kinds.count("counting_error") == 1
    undo = [e for e in done.events if e.kind == "undo"]
    assert [e.data["kind"] for e in undo] == ["mark", "counting_error", "mark"]
    with pytest.raises(Conflict, match="completed"):
        service.undo(s.id)


def test_a_session_stopped_early_is_incomplete_and_not_in_the_results(
    service: StudyService, clock: FakeClock
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01", seed=1))
    times = []
    for k in range(4):
        s = service.start_next(p.id)
        for _ in range(6):
            clock.advance(3.0 + k)
            service.mark(s.id)
        clock.advance(5.0)  # the clinician's reaction: not part of the time
        times.append(service.stop(s.id).duration_s)
    assert times == pytest.approx([18.0, 24.0, 30.0, 36.0])
    s = service.start_next(p.id)
    clock.advance(2.0)
    service.mark(s.id)
    early = service.stop(s.id)
    assert early.status == "incomplete" and early.duration_s is None
    row = next(r for r in service.results().participants if r.participant_code == "P01")
    mode = early.mode
    assert row.shared.n + row.manual.n == 4
    assert all(t in times for t in (*row.shared.times_s, *row.manual.times_s))
    assert service.participant(p.id).completed == 4
    assert service.participant(p.id).next_session is not None
    assert service.participant(p.id).next_session.ordinal == 5  # type: ignore[union-attr]
    new = service.redo(early.id)
    assert new.status == "scheduled" and new.ordinal == early.ordinal and new.mode == mode
    assert service.session(early.id).status == "redone"


def test_counting_error_notes_and_participant_edits(
    service: StudyService, clock: FakeClock
) -> None:
    p = service.create_participant(ParticipantCreate(code="P01", seed=1, notes="x"))
    s = service.start_next(p.id)
    clock.advance(1.0)
    d = service.counting_error(s.id, "said 85")
    [err] = d.counting_error_list
    assert err.note == "said 85"
    d = service.note(s.id, err.seq, "said 85 after 87")
    assert d.counting_error_list[0].note == "said 85 after 87"
    for _ in range(6):
        service.mark(s.id)
    service.stop(s.id)
    d = service.note(s.id, err.seq, "said 85; corrected at once")  # after the session
    assert d.counting_error_list[0].note == "said 85; corrected at once"
    assert [e.kind for e in d.events][-1] == "note"
    assert d.events[-1].seq == d.events[-2].seq + 1
    with pytest.raises(NotFound, match="no counting error"):
        service.note(s.id, 0, "the start event is not a counting error")

    from server.study.schemas import ParticipantUpdate

    q = service.create_participant(ParticipantCreate(code="P02"))
    e = service.update_participant(p.id, ParticipantUpdate(notes="left-handed"))
    assert e.code == "P01" and e.notes == "left-handed" and e.seed == 1
    e = service.update_participant(p.id, ParticipantUpdate(code="P01b"))
    assert e.code == "P01b" and e.notes == "left-handed" and len(e.schedule) == 24
    with pytest.raises(Conflict, match="exists"):
        service.update_participant(p.id, ParticipantUpdate(code=q.code))
    with pytest.raises(NotFound):
        service.update_participant(999, ParticipantUpdate(notes=""))
