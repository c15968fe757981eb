"""The study service: participants, the session state machine and crash-safe recording.

Every write goes through one writer thread (:class:`~server.study.writer.StudyWriter`)
that owns the database writes, so events get gap-free sequence numbers in the order they
happened.

- Acknowledged operations (start, mark, undo, stop, counting error, note, resume, redo,
  participant edits) submit a
  job and wait until it is **committed** (SQLite: WAL + ``synchronous=FULL``, so it is
  on disk) before they return; the REST API answers only then.
- Telemetry events (:meth:`StudyService.record`, from the console's control-loop
  thread through :class:`server.study.recorder.ConsoleRecorder`) are queued without
  blocking; the writer commits them in small batches as they arrive.

At start-up (:meth:`StudyService.recover`, called by the constructor) sessions left
``running`` by a server that died are marked ``interrupted`` (with an ``interrupted``
event). An interrupted session is *resumed* (session time continues from its last
recorded event; the time the server was down is not counted) or *redone* (the row
becomes ``redone``; a new attempt of the same schedule slot, with a fresh dual-task
start number, is scheduled).

Session time is measured on the service's monotonic clock from ``start``. The time of a
session (``duration_s``, what Table III uses) is the session time of its **sixth mark**:
the task ends with the last grasp-and-place action, not when the clinician presses Stop
(``stop_s`` keeps that time too). A session stopped with fewer than six marks is
``incomplete``: it has no time and does not count in the results (redo it).

Nothing is deleted: *undo* of the last mark or counting error is an ``undo`` event naming
the event it cancels, and an edited counting-error note is a ``note`` event; the counts,
splits and notes the API answers are computed from the live (not undone) events.

Only one session runs at a time (the console drives one arm).

Several consoles may share one database: a running session of another console that is
still up is never interrupted, and a participant's sessions run on one console at a
time (:mod:`server.study.consoles`).
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from core.errors import UserError
from server.db.engine import Database
from server.db.tables import utcnow
from server.study import schemas
from server.study.consoles import ConsoleLease, session_owner
from server.study.events import (
    RunningSession,
    default_seed,
    live_events,
    redo_start_number,
)
from server.study.models import Participant, SessionEvent, StudySession
from server.study.protocol import (
    ACTIONS_PER_SESSION,
    counting_sequence,
    first_mode,
    near_row_objects,
    participant_schedule,
    session_actions,
)
from server.study.stats import SessionTime, results
from server.study.writer import StudyWriter

log = logging.getLogger(__name__)

#: Session states a redo accepts.
REDOABLE: tuple[str, ...] = ("interrupted", "incomplete", "completed")


class NotFound(UserError):
    """A participant or session id that does not exist (HTTP 404)."""


class Conflict(UserError):
    """An operation not allowed in the current state (HTTP 409)."""


class StudyService:
    """Participants, sessions and events over an open :class:`Database`."""

    def __init__(
        self,
        db: Database,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_session_start: Callable[[str], None] | None = None,
        recover: bool = True,
    ) -> None:
        self.db = db
        self._clock = clock
        self._lock = threading.Lock()
        self._running: RunningSession | None = None
        self.on_session_start = on_session_start
        #: Called with (session id, kind, session time, data) for each event of the running
        #: session, on the store's writer thread; must not block (the recording's hook).
        self.event_listeners: list[Callable[[int, str, float, dict[str, Any]], None]] = []
        #: this console's token, recorded in the start/resume events of its sessions
        self.console = uuid.uuid4().hex
        # Only consoles (server processes) hold a lease and recover: a tool that opens the
        # database beside them (grasp study results) must not interrupt their sessions.
        self.lease: ConsoleLease | None = None
        if recover:
            self.lease = ConsoleLease(db, self.console)
            self.lease.acquire()
        self._writer = StudyWriter(db)
        try:
            self.recovered = self.recover() if recover else []
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self._writer.close()
        if self.lease is not None:
            self.lease.release()

    # -- start-up ------------------------------------------------------------------------
    def recover(self) -> list[int]:
        """Mark sessions left ``running`` by a console that is no longer up as
        ``interrupted``; returns their ids."""

        def job(s: Session) -> list[int]:
            running = select(StudySession).where(StudySession.status == "running")
            # FOR UPDATE: consoles starting together interrupt each session once
            rows = s.scalars(running.order_by(StudySession.id).with_for_update()).all()
            return [row.id for row in rows if self._interrupt_if_orphaned(s, row)]

        ids = self._writer.call(job)
        if ids:
            log.warning("sessions %s were running when the server stopped: interrupted", ids)
        return ids

    def _interrupt_if_orphaned(self, s: Session, row: StudySession) -> bool:
        """Mark the running ``row`` interrupted unless a live console (this one included)
        runs it."""
        if self._running is not None and self._running.session_id == row.id:
            return False
        if self.lease is None or self.lease.alive(s, session_owner(s, row.id)):
            return False  # without a lease of its own a store cannot tell who is alive
        last = s.execute(
            select(func.max(SessionEvent.seq), func.max(SessionEvent.t)).where(
                SessionEvent.session_id == row.id
            )
        ).one()
        seq = -1 if last[0] is None else int(last[0])
        s.add(
            SessionEvent(
                session_id=row.id,
                seq=seq + 1,
                t=float(last[1] or 0.0),
                kind="interrupted",
                data={"reason": "server stopped while the session was running"},
            )
        )
        row.status = "interrupted"
        return True

    # -- participants ----------------------------------------------------------------------
    def create_participant(self, body: schemas.ParticipantCreate) -> schemas.ParticipantDetail:
        def job(s: Session) -> int:
            if s.get_bind().dialect.name == "postgresql":
                # consoles adding participants at once must not hand out one index twice
                # (reads go on; other additions wait for this commit)
                s.execute(text("LOCK TABLE participants IN SHARE ROW EXCLUSIVE MODE"))
            if s.scalar(select(Participant.id).where(Participant.code == body.code)) is not None:
                raise Conflict(f"participant {body.code!r} exists; pick another code")
            index = int(s.scalar(select(func.count(Participant.id))) or 0)
            seed = default_seed(body.code) if body.seed is None else int(body.seed)
            p = Participant(
                code=body.code,
                index=index,
                seed=seed,
                first_mode=first_mode(index),
                notes=body.notes,
            )
            s.add(p)
            s.flush()
            for plan in participant_schedule(index, seed):
                s.add(
                    StudySession(
                        participant_id=p.id,
                        ordinal=plan.ordinal,
                        attempt=0,
                        mode=plan.mode,
                        set_index=plan.set_index,
                        permutation=list(plan.permutation),
                        start_number=plan.start_number,
                        status="scheduled",
                    )
                )
            return p.id

        pid = self._writer.call(job)
        log.info("participant %s created (id %d)", body.code, pid)
        return self.participant(pid)

    def update_participant(
        self, pid: int, body: schemas.ParticipantUpdate
    ) -> schemas.ParticipantDetail:
        """Change a participant's code or notes (the seed, index and schedule stay)."""

        def job(s: Session) -> None:
            p = s.get(Participant, pid)
            if p is None:
                raise NotFound(f"participant {pid} does not exist")
            if body.code is not None and body.code != p.code:
                clash = s.scalar(select(Participant.id).where(Participant.code == body.code))
                if clash is not None:
                    raise Conflict(f"participant {body.code!r} exists; pick another code")
                p.code = body.code
            if body.notes is not None:
                p.notes = body.notes

        self._writer.call(job)
        log.info("participant %d edited", pid)
        return self.participant(pid)

    def participants(self) -> list[schemas.Participant]:
        with self.db.session() as s:
            out = []
            for p in s.scalars(select(Participant).order_by(Participant.index)):
                done, total = self._progress(s, p.id)
                out.append(self._participant_out(p, done, total))
            return out

    def participant(self, pid: int) -> schemas.ParticipantDetail:
        with self.db.session() as s:
            p = s.get(Participant, pid)
            if p is None:
                raise NotFound(
                    f"participant {pid} does not exist; list them with GET /api/participants"
                )
            rows = s.scalars(
                select(StudySession)
                .where(StudySession.participant_id == pid)
                .order_by(StudySession.ordinal, StudySession.attempt)
            ).all()
            sched = [self._summary(r) for r in rows]
            done, total = self._progress(s, pid)
            nxt = next((x for x in sched if x.status == "scheduled"), None)
            base = self._participant_out(p, done, total)
            return schemas.ParticipantDetail(**base.model_dump(), schedule=sched, next_session=nxt)

    @staticmethod
    def _progress(s: Session, pid: int) -> tuple[int, int]:
        done = s.scalar(
            select(func.count(StudySession.id)).where(
                StudySession.participant_id == pid, StudySession.status == "completed"
            )
        )
        total = s.scalar(
            select(func.count(func.distinct(StudySession.ordinal))).where(
                StudySession.participant_id == pid
            )
        )
        return int(done or 0), int(total or 0)

    @staticmethod
    def _participant_out(p: Participant, done: int, total: int) -> schemas.Participant:
        return schemas.Participant(
            id=p.id,
            code=p.code,
            index=p.index,
            seed=p.seed,
            first_mode=p.first_mode,  # type: ignore[arg-type]
            notes=p.notes,
            created_at=utc(p.created_at) or p.created_at,
            completed=done,
            total=total,
        )

    @staticmethod
    def _summary(r: StudySession) -> schemas.SessionSummary:
        return schemas.SessionSummary(
            id=r.id,
            participant_id=r.participant_id,
            ordinal=r.ordinal,
            attempt=r.attempt,
            mode=r.mode,  # type: ignore[arg-type]
            set_index=r.set_index,
            permutation=list(r.permutation),
            near_row=near_row_objects(r.permutation),
            start_number=r.start_number,
            status=r.status,  # type: ignore[arg-type]
            started_at=utc(r.started_at),
            stopped_at=utc(r.stopped_at),
            duration_s=r.duration_s,
            stop_s=r.stop_s,
            counting_errors=r.counting_errors,
            marks=r.marks,
            recordings=list(r.recordings or []),
        )

    # -- the running session -------------------------------------------------------------------
    @property
    def running_session_id(self) -> int | None:
        r = self._running
        return None if r is None else r.session_id

    def session_time(self) -> float | None:
        r = self._running
        return None if r is None else r.offset + (self._clock() - r.t0)

    def _event(
        self, s: Session, r: RunningSession, kind: str, t: float, data: dict[str, Any]
    ) -> None:
        s.add(SessionEvent(session_id=r.session_id, seq=r.seq, t=t, kind=kind, data=data))
        r.seq += 1
        for listener in self.event_listeners:
            try:
                listener(r.session_id, kind, t, data)
            except Exception:
                log.exception("session event listener %r failed", listener)

    def link_recording(self, sid: int, name: str) -> None:
        """Add recording file ``name`` to session ``sid`` (queued, never blocks)."""

        def job(s: Session) -> None:
            row = s.get(StudySession, sid)
            if row is not None:
                row.recordings = [*row.recordings, name]

        self._writer.put(job)

    def _require_running(self, sid: int) -> RunningSession:
        r = self._running
        if r is None or r.session_id != sid:
            with self.db.session() as s:
                row = s.get(StudySession, sid)
                if row is None:
                    raise NotFound(f"session {sid} does not exist")
                raise Conflict(f"session {sid} is {row.status}, not running")
        return r

    def start_next(self, participant_id: int) -> schemas.SessionDetail:
        """Start the participant's next scheduled session."""
        with self._lock:
            if self._running is not None:
                busy = self._running.session_id
                raise Conflict(f"session {busy} is running; stop it before starting another")
            now = self._clock()
            orphaned: list[int] = []

            def job(s: Session) -> RunningSession | None:
                # the row lock makes a participant's starts on several consoles take turns
                p = s.get(Participant, participant_id, with_for_update=True)
                if p is None:
                    raise NotFound(f"participant {participant_id} does not exist")
                busy = s.scalars(
                    select(StudySession).where(
                        StudySession.participant_id == participant_id,
                        StudySession.status == "running",
                    )
                ).first()
                if busy is not None:
                    if self._interrupt_if_orphaned(s, busy):
                        orphaned.append(busy.id)
                        return None  # commit the interruption, then refuse below
                    raise Conflict(
                        f"participant {p.code} has session {busy.id} running on another "
                        f"console; stop it there first"
                    )
                row = s.scalars(
                    select(StudySession)
                    .where(
                        StudySession.participant_id == participant_id,
                        StudySession.status == "scheduled",
                    )
                    .order_by(StudySession.ordinal, StudySession.attempt)
                    .limit(1)
                ).first()
                if row is None:
                    raise Conflict(f"participant {p.code} has no scheduled session left")
                row.status = "running"
                row.started_at = utcnow()
                r = RunningSession(row.id, participant_id, now, 0.0, 0, row.mode)
                self._event(
                    s,
                    r,
                    "start",
                    0.0,
                    {
                        "mode": row.mode,
                        "permutation": list(row.permutation),
                        "start_number": row.start_number,
                        "ordinal": row.ordinal,
                        "attempt": row.attempt,
                        "console": self.console,
                    },
                )
                return r

            r = self._writer.call(job)
            if r is None:
                raise Conflict(
                    f"session {orphaned[0]} was left running by a console that stopped; "
                    f"it is interrupted now: resume or redo it"
                )
            self._running = r
        log.info("session %d started (%s)", r.session_id, r.mode)
        if self.on_session_start is not None:
            try:
                self.on_session_start(r.mode)
            except Exception:
                log.exception("switching the console to %s mode failed", r.mode)
        return self.session(r.session_id)

    def mark(self, sid: int) -> schemas.SessionDetail:
        """A split: the current action is done."""
        with self._lock:
            r = self._require_running(sid)
            if r.marks >= ACTIONS_PER_SESSION:
                raise Conflict(f"all {ACTIONS_PER_SESSION} actions are marked; stop the session")
            t = r.offset + (self._clock() - r.t0)

            def job(s: Session) -> int:
                row = s.get(StudySession, sid)
                assert row is not None
                seq = r.seq
                self._event(s, r, "mark", t, {"step": r.marks, "split_s": t - r.last_mark_t})
                row.marks = r.marks + 1
                return seq

            seq = self._writer.call(job)
            r.mark_times.append(t)
            r.undoable.append((seq, "mark"))
        return self.session(sid)

    def undo(self, sid: int) -> schemas.SessionDetail:
        """Cancel the newest live mark or counting error of the running session: an
        ``undo`` event that names it (the event itself stays)."""
        with self._lock:
            r = self._require_running(sid)
            if not r.undoable:
                raise Conflict(f"session {sid} has no mark or counting error to undo")
            seq, kind = r.undoable[-1]
            t = r.offset + (self._clock() - r.t0)

            def job(s: Session) -> None:
                row = s.get(StudySession, sid)
                assert row is not None
                self._event(s, r, "undo", t, {"undoes": seq, "kind": kind})
                if kind == "mark":
                    row.marks = r.marks - 1
                else:
                    row.counting_errors = max(0, row.counting_errors - 1)

            self._writer.call(job)
            r.undoable.pop()
            if kind == "mark":
                r.mark_times.pop()
        log.info("session %d: %s (event %d) undone", sid, kind, seq)
        return self.session(sid)

    def counting_error(self, sid: int, note: str = "") -> schemas.SessionDetail:
        with self._lock:
            r = self._require_running(sid)
            t = r.offset + (self._clock() - r.t0)

            def job(s: Session) -> int:
                row = s.get(StudySession, sid)
                assert row is not None
                row.counting_errors += 1
                seq = r.seq
                self._event(s, r, "counting_error", t, {"note": note})
                return seq

            seq = self._writer.call(job)
            r.undoable.append((seq, "counting_error"))
        return self.session(sid)

    def note(self, sid: int, seq: int, note: str) -> schemas.SessionDetail:
        """Set the note of counting error ``seq`` of session ``sid`` (running or not):
        a ``note`` event; the first note stays in the counting-error event."""
        with self._lock:
            r = self._running if self.running_session_id == sid else None
            now_t = None if r is None else r.offset + (self._clock() - r.t0)

            def job(s: Session) -> None:
                row = s.get(StudySession, sid)
                if row is None:
                    raise NotFound(f"session {sid} does not exist")
                evs = s.scalars(
                    select(SessionEvent)
                    .where(SessionEvent.session_id == sid)
                    .order_by(SessionEvent.seq)
                ).all()
                if seq not in {e.seq for e in live_events(evs).errors}:
                    raise NotFound(
                        f"session {sid} has no counting error {seq}; the session detail "
                        f"lists them under counting_error_list"
                    )
                data = {"for_seq": seq, "note": note}
                if r is not None and now_t is not None:
                    self._event(s, r, "note", now_t, data)
                    return
                last_t = max((e.t for e in evs), default=0.0)
                s.add(
                    SessionEvent(
                        session_id=sid, seq=evs[-1].seq + 1, t=last_t, kind="note", data=data
                    )
                )

            self._writer.call(job)
        return self.session(sid)

    def stop(self, sid: int) -> schemas.SessionDetail:
        """End the session. With six marks it is ``completed`` and its time is the time
        of the sixth mark; with fewer it is ``incomplete`` (no time, not in the
        results). The session time at Stop is kept as ``stop_s`` either way."""
        with self._lock:
            r = self._require_running(sid)
            t = r.offset + (self._clock() - r.t0)
            complete = r.marks >= ACTIONS_PER_SESSION
            duration = r.mark_times[ACTIONS_PER_SESSION - 1] if complete else None

            def job(s: Session) -> None:
                row = s.get(StudySession, sid)
                assert row is not None
                self._event(s, r, "stop", t, {"marks": r.marks})
                r.closed = True
                row.status = "completed" if complete else "incomplete"
                row.stopped_at = utcnow()
                row.stop_s = t
                row.duration_s = duration

            self._writer.call(job)
            self._running = None
        if duration is not None:
            log.info("session %d completed in %.2f s (stopped at %.2f s)", sid, duration, t)
        else:
            log.info("session %d stopped with %d of 6 marks: incomplete", sid, r.marks)
        return self.session(sid)

    def resume(self, sid: int) -> schemas.SessionDetail:
        """Continue an interrupted session; its clock resumes at its last event."""
        with self._lock:
            if self._running is not None:
                raise Conflict(f"session {self._running.session_id} is running; stop it first")
            now = self._clock()

            def job(s: Session) -> RunningSession:
                row = s.get(StudySession, sid, with_for_update=True)
                if row is None:
                    raise NotFound(f"session {sid} does not exist")
                if row.status != "interrupted":
                    raise Conflict(f"session {sid} is {row.status}; only interrupted ones resume")
                evs = s.scalars(
                    select(SessionEvent)
                    .where(SessionEvent.session_id == sid)
                    .order_by(SessionEvent.seq)
                ).all()
                offset = max((e.t for e in evs), default=0.0)
                live = live_events(evs)
                r = RunningSession(
                    sid,
                    row.participant_id,
                    now,
                    offset,
                    (evs[-1].seq + 1) if evs else 0,
                    row.mode,
                    mark_times=[e.t for e in live.marks],
                    undoable=live.undoable,
                )
                row.status = "running"
                self._event(s, r, "resume", offset, {"marks": r.marks, "console": self.console})
                return r

            r = self._writer.call(job)
            self._running = r
        if self.on_session_start is not None:
            try:
                self.on_session_start(r.mode)
            except Exception:
                log.exception("switching the console to %s mode failed", r.mode)
        return self.session(sid)

    def redo(self, sid: int) -> schemas.SessionDetail:
        """Discard an interrupted, incomplete or completed session and schedule it again
        (the old row stays, as ``redone``); returns the new (scheduled) attempt."""
        with self._lock:
            if self._running is not None and self._running.session_id == sid:
                raise Conflict(f"session {sid} is running; stop it before redoing it")

            def job(s: Session) -> int:
                row = s.get(StudySession, sid, with_for_update=True)
                if row is None:
                    raise NotFound(f"session {sid} does not exist")
                if row.status not in REDOABLE:
                    raise Conflict(
                        f"session {sid} is {row.status}; only interrupted, incomplete or "
                        f"completed sessions can be redone"
                    )
                p = s.get(Participant, row.participant_id)
                assert p is not None
                attempt = (
                    int(
                        s.scalar(
                            select(func.max(StudySession.attempt)).where(
                                StudySession.participant_id == row.participant_id,
                                StudySession.ordinal == row.ordinal,
                            )
                        )
                        or 0
                    )
                    + 1
                )
                row.status = "redone"
                new = StudySession(
                    participant_id=row.participant_id,
                    ordinal=row.ordinal,
                    attempt=attempt,
                    mode=row.mode,
                    set_index=row.set_index,
                    permutation=list(row.permutation),
                    start_number=redo_start_number(p.seed, p.index, row.ordinal, attempt),
                    status="scheduled",
                )
                s.add(new)
                s.flush()
                return new.id

            new_id = self._writer.call(job)
        log.info("session %d redone as %d", sid, new_id)
        return self.session(new_id)

    # -- telemetry ------------------------------------------------------------------------
    def record(self, kind: str, data: dict[str, Any]) -> bool:
        """Queue one telemetry event for the running session (never blocks); False when
        no session runs."""
        r = self._running
        if r is None:
            return False
        t = r.offset + (self._clock() - r.t0)

        def job(s: Session) -> None:
            if not r.closed:  # the session had not stopped when the writer got here
                self._event(s, r, kind, t, data)

        self._writer.put(job)
        return True

    def flush(self) -> None:
        """Wait until every queued event is committed."""
        self._writer.call(lambda s: None)

    # -- reading --------------------------------------------------------------------------
    def current_instruction(self, sid: int | None = None) -> schemas.Instruction | None:
        """What the operator screen shows for session ``sid`` (the running one)."""
        sid = self.running_session_id if sid is None else sid
        if sid is None:
            return None
        with self.db.session() as s:
            row = s.get(StudySession, sid)
            if row is None:
                raise NotFound(f"session {sid} does not exist")
            return self._instruction(row)

    @staticmethod
    def _instruction(row: StudySession) -> schemas.Instruction | None:
        if row.marks >= ACTIONS_PER_SESSION or row.status in ("completed", "redone"):
            return None
        a = session_actions(row.permutation)[row.marks]
        return schemas.Instruction(
            step=a.step,
            of=ACTIONS_PER_SESSION,
            object=a.object.name,
            grasp_angle_deg=a.object.grasp_angle_deg,
            from_mark=a.from_mark,
            to_mark=a.to_mark,
            text=a.instruction,
        )

    def session(self, sid: int, *, events: bool = True) -> schemas.SessionDetail:
        with self.db.session() as s:
            row = s.get(StudySession, sid)
            if row is None:
                raise NotFound(f"session {sid} does not exist")
            p = s.get(Participant, row.participant_id)
            assert p is not None
            evs = s.scalars(
                select(SessionEvent)
                .where(SessionEvent.session_id == sid)
                .order_by(SessionEvent.seq)
            ).all()
            live = live_events(evs)
            splits = []
            prev = 0.0
            for i, e in enumerate(live.marks):
                splits.append(schemas.Split(step=i, t=e.t, split_s=e.t - prev))
                prev = e.t
            return schemas.SessionDetail(
                **self._summary(row).model_dump(),
                participant_code=p.code,
                instruction=self._instruction(row),
                splits=splits,
                counting_error_list=[
                    schemas.CountingError(seq=e.seq, t=e.t, note=live.notes.get(e.seq, ""))
                    for e in live.errors
                ],
                can_undo=bool(live.undoable) and row.status == "running",
                events=[
                    schemas.Event(
                        seq=e.seq, t=e.t, wall=utc(e.wall) or e.wall, kind=e.kind, data=e.data
                    )
                    for e in evs
                ]
                if events
                else [],
                counting=counting_sequence(row.start_number, 12),
            )

    def results(self) -> schemas.Results:
        with self.db.session() as s:
            parts = s.execute(
                select(Participant.id, Participant.code).order_by(Participant.index)
            ).all()
            rows = s.execute(
                select(
                    StudySession.participant_id,
                    Participant.code,
                    StudySession.mode,
                    StudySession.ordinal,
                    StudySession.duration_s,
                )
                .join(Participant, Participant.id == StudySession.participant_id)
                .where(StudySession.status == "completed")
            ).all()
        times = [
            SessionTime(int(pid), str(code), _mode(mode), int(o), float(d))
            for pid, code, mode, o, d in rows
            if d is not None
        ]
        return results(times, [(int(i), str(c)) for i, c in parts])


def utc(d: dt.datetime | None) -> dt.datetime | None:
    """SQLite returns naive datetimes; mark them UTC."""
    if d is None or d.tzinfo is not None:
        return d
    return d.replace(tzinfo=dt.UTC)


def _mode(m: str) -> schemas.Mode:
    if m not in ("shared", "manual"):
        raise ValueError(f"unknown mode {m!r} in the database")
    return "shared" if m == "shared" else "manual"
