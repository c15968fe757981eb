"""The study REST API (docs/study.md): participants, sessions, results.

Every route reads the :class:`~server.study.service.StudyService` from
``app.state.study`` (set by :func:`attach_study`); without one they answer 503.
Handlers that write wait for the commit of what they acknowledge; they run on the
thread pool (plain ``def``, or ``run_in_threadpool``), never on the event loop.

Access control is one router-level dependency, :func:`study_access`: every route needs
a logged-in user of ``app.state.auth`` (401); the writing routes (POST, PUT, PATCH) need the
admin or clinician role (403 for operators and observers).

Starting or resuming a session first switches the console (``app.state.console``,
when it is one) to the session's control mode, so the session runs in the mode the
protocol scheduled.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import PlainTextResponse
from fastapi.routing import APIRoute
from starlette.requests import HTTPConnection, Request
from starlette.responses import Response

from core.errors import UserError
from server.auth.deps import SAFE_METHODS, current_user
from server.routes.deps import DbId, EventSeq
from server.study import schemas
from server.study.export import plot_data, results_csv
from server.study.service import Conflict, NotFound, StudyService

log = logging.getLogger(__name__)

#: Roles that may change study data (the others read).
STUDY_WRITE_ROLES: frozenset[str] = frozenset({"admin", "clinician"})


def study_access(conn: HTTPConnection) -> None:
    """Logged in to read; admin or clinician to write."""
    if getattr(conn.app.state, "auth", None) is None:
        raise HTTPException(503, "the study API needs accounts; the server has no access control")
    user = current_user(conn)
    if conn.scope.get("method") not in SAFE_METHODS and user.role not in STUDY_WRITE_ROLES:
        raise HTTPException(
            403,
            f"{user.role}s may not change study data; needs one of: "
            f"{', '.join(sorted(STUDY_WRITE_ROLES))}",
        )


def _http(e: UserError) -> HTTPException:
    if isinstance(e, NotFound):
        return HTTPException(404, str(e))
    if isinstance(e, Conflict):
        return HTTPException(409, str(e))
    return HTTPException(400, str(e))


class _StudyRoute(APIRoute):
    """Answers a :class:`UserError` from any study route as 404 (not found), 409
    (conflict) or 400 (bad request), with its message as the detail."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def answer(request: Request) -> Response:
            try:
                return await handler(request)
            except UserError as e:
                raise _http(e) from None

        return answer


router = APIRouter(
    prefix="/api",
    tags=["study"],
    dependencies=[Depends(study_access)],
    route_class=_StudyRoute,
)


def get_study(conn: HTTPConnection) -> StudyService:
    svc: StudyService | None = getattr(conn.app.state, "study", None)
    if svc is None:
        raise HTTPException(
            503, "study storage is not enabled; start the server with a study database"
        )
    return svc


StudyDep = Annotated[StudyService, Depends(get_study)]


def attach_study(app: FastAPI, service: StudyService) -> None:
    """Make ``service`` the study store of ``app``; when the app's console accepts
    listeners, a :class:`~server.study.recorder.ConsoleRecorder` records it into the
    running session."""
    app.state.study = service
    console: Any = getattr(app.state, "console", None)
    if hasattr(console, "tick_listeners") and hasattr(console, "control_listeners"):
        from server.study.recorder import ConsoleRecorder

        old = getattr(app.state, "study_recorder", None)
        if old is not None:
            old.detach()
        rec = ConsoleRecorder(service)
        rec.attach(console)
        app.state.study_recorder = rec


async def _switch_mode(request: Request, mode: schemas.Mode) -> None:
    """Put the console in ``mode`` (no-op without a console)."""
    console: Any = getattr(request.app.state, "console", None)
    if console is None or not hasattr(console, "update_settings"):
        return
    from server.wire.protocol import SettingsUpdate

    if console.get_settings().mode != mode:
        await console.update_settings(SettingsUpdate(mode=mode))
        log.info("console switched to %s mode for the study session", mode)


@router.get("/participants", response_model=list[schemas.Participant])
def list_participants(study: StudyDep) -> list[schemas.Participant]:
    return study.participants()


@router.post("/participants", response_model=schemas.ParticipantDetail, status_code=201)
def create_participant(
    body: schemas.ParticipantCreate, study: StudyDep
) -> schemas.ParticipantDetail:
    return study.create_participant(body)


@router.get("/participants/{pid}", response_model=schemas.ParticipantDetail)
def get_participant(pid: DbId, study: StudyDep) -> schemas.ParticipantDetail:
    return study.participant(pid)


@router.patch("/participants/{pid}", response_model=schemas.ParticipantDetail)
def update_participant(
    pid: DbId, body: schemas.ParticipantUpdate, study: StudyDep
) -> schemas.ParticipantDetail:
    """Change a participant's code or notes."""
    return study.update_participant(pid, body)


async def _recording_problem(request: Request, without_recording: bool) -> str | None:
    """Why the session could not be recorded now (a test write into the recordings
    folder), or None; a 409 when it cannot and ``without_recording`` is not set."""
    rec: Any = getattr(request.app.state, "recording", None)
    problem = None if rec is None else await run_in_threadpool(rec.probe)
    if problem is not None and not without_recording:
        raise Conflict(
            f"the session cannot be recorded: {problem}. Fix the recordings folder, or "
            "start the session without recording (without_recording: true)"
        )
    return problem


async def _note_unrecorded(
    request: Request, study: StudyService, sid: int, problem: str | None
) -> None:
    """A session started without recording: audited, and on the session's record."""
    if problem is None:
        return
    user = current_user(request)
    auth: Any = getattr(request.app.state, "auth", None)
    if auth is not None:
        await run_in_threadpool(
            auth.audit.write,
            "session.start_unrecorded",
            user.username,
            session_id=sid,
            reason=problem,
        )
    study.record("recording", {"state": "not_recorded", "reason": problem, "by": user.username})
    log.warning("session %s started without recording by %s: %s", sid, user.username, problem)


@router.post("/sessions", response_model=schemas.SessionDetail, status_code=201)
async def start_session(
    body: schemas.SessionStart, study: StudyDep, request: Request
) -> schemas.SessionDetail:
    """Start the participant's next scheduled session (answers once it is on disk).

    When the console records but cannot write a recording now (a read-only or full
    folder), the start is refused (409, with the reason) unless the body says
    ``without_recording: true``; that start is audited (``session.start_unrecorded``)
    and the session's record gets a ``recording`` event saying it was not recorded."""
    if study.running_session_id is not None:
        raise Conflict(f"session {study.running_session_id} is running; stop it first")
    p = await run_in_threadpool(study.participant, body.participant_id)
    if p.next_session is None:
        raise Conflict(f"participant {p.code} has no scheduled session left")
    problem = await _recording_problem(request, body.without_recording)
    await _switch_mode(request, p.next_session.mode)
    out = await run_in_threadpool(study.start_next, body.participant_id)
    await _note_unrecorded(request, study, out.id, problem)
    return out


@router.get("/sessions/current", response_model=schemas.SessionDetail | None)
def current_session(study: StudyDep) -> schemas.SessionDetail | None:
    """The running session (without its events), or null."""
    sid = study.running_session_id
    return None if sid is None else study.session(sid, events=False)


@router.get("/sessions/{sid}", response_model=schemas.SessionDetail)
def get_session(sid: DbId, study: StudyDep) -> schemas.SessionDetail:
    return study.session(sid)


@router.post("/sessions/{sid}/mark", response_model=schemas.SessionDetail)
def mark(sid: DbId, study: StudyDep) -> schemas.SessionDetail:
    return study.mark(sid)


@router.post("/sessions/{sid}/undo", response_model=schemas.SessionDetail)
def undo(sid: DbId, study: StudyDep) -> schemas.SessionDetail:
    """Cancel the newest mark or counting error (recorded as an ``undo`` event)."""
    return study.undo(sid)


@router.post("/sessions/{sid}/stop", response_model=schemas.SessionDetail)
def stop(sid: DbId, study: StudyDep) -> schemas.SessionDetail:
    return study.stop(sid)


@router.post("/sessions/{sid}/counting-error", response_model=schemas.SessionDetail)
def counting_error(
    sid: DbId, study: StudyDep, body: schemas.CountingErrorIn | None = None
) -> schemas.SessionDetail:
    return study.counting_error(sid, "" if body is None else body.note)


@router.put("/sessions/{sid}/counting-errors/{seq}/note", response_model=schemas.SessionDetail)
def counting_error_note(
    sid: DbId, seq: EventSeq, body: schemas.NoteIn, study: StudyDep
) -> schemas.SessionDetail:
    """Set the note of counting error ``seq`` (recorded as a ``note`` event)."""
    return study.note(sid, seq, body.note)


@router.post("/sessions/{sid}/resume", response_model=schemas.SessionDetail)
async def resume(
    sid: DbId,
    study: StudyDep,
    request: Request,
    without_recording: Annotated[bool, Query()] = False,
) -> schemas.SessionDetail:
    """Resume an interrupted session (a new recording file); refused like a start while
    recording cannot work, unless ``?without_recording=true`` (audited)."""
    s = await run_in_threadpool(study.session, sid, events=False)
    if s.status != "interrupted":
        raise Conflict(f"session {sid} is {s.status}; only interrupted ones resume")
    problem = await _recording_problem(request, without_recording)
    await _switch_mode(request, s.mode)
    out = await run_in_threadpool(study.resume, sid)
    await _note_unrecorded(request, study, sid, problem)
    return out


@router.post("/sessions/{sid}/redo", response_model=schemas.SessionDetail, status_code=201)
def redo(sid: DbId, study: StudyDep) -> schemas.SessionDetail:
    """Discard the session; answers the new scheduled attempt of its slot."""
    return study.redo(sid)


@router.get("/results", response_model=schemas.Results)
def get_results(study: StudyDep) -> schemas.Results:
    return study.results()


@router.get("/results.csv", response_class=PlainTextResponse)
def get_results_csv(study: StudyDep) -> PlainTextResponse:
    return PlainTextResponse(
        results_csv(study.results()),
        media_type="text/csv",
        headers={"Content-Disposition": 'attachment; filename="results.csv"'},
    )


@router.get("/results/plot")
def get_plot_data(study: StudyDep) -> dict[str, object]:
    return plot_data(study.results())
