"""Sessions: start, marks, stop, counting errors, instructions, acknowledged ⇒ on disk,
recovery of a session left running, resume and redo."""

from __future__ import annotations

import pytest

from server.db import Database, open_database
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
    assert done.status == "completed" and done.duration_s == pytest.approx(34.0)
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
        assert done.duration_s == pytest.approx(11.0)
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
