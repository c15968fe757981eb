"""Recordings (docs/recording.md): the console's record toggle (``GET``/``PUT
/api/recording``: any logged-in user reads, operators, clinicians and admins change it)
and the files of study sessions (download, the dashboard's timeline and camera frames:
same access as the study API).

Files live in ``app.state.recordings_dir``; a session names its files (in the order they
were recorded: a resumed session has one per start), addressed here by position ``n``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.requests import HTTPConnection

from core.errors import UserError
from server.auth.deps import AuthDep, CurrentUser, Writer
from server.routes.deps import DbId
from server.routes.study import get_study, study_access
from server.study.service import NotFound, StudyService

#: Position of a file in the session's list of recordings.
RecordingNo = Annotated[int, PathParam(ge=0, le=10_000, description="recording number")]
StudyDep = Annotated[StudyService, Depends(get_study)]

router = APIRouter(prefix="/api", tags=["recordings"])
#: The session recordings: same access as the study API.
sessions = APIRouter(dependencies=[Depends(study_access)])


class RecordingState(BaseModel):
    available: bool = True  # this server records (false: the toggle does nothing)
    recording: bool  # a file is open
    file: str | None
    session_id: int | None  # the study session being recorded, if that is what it is
    free_run: bool  # runs outside study sessions are recorded (the console's toggle)
    dropped: int  # items the current file lost to a full queue
    error: str | None = None  # the last file could not be made or failed (disk full…)


class RecordingToggle(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    free_run: bool


class EstimateSeries(BaseModel):
    t: list[float]
    p: list[float | None]
    entropy: list[float | None]
    mutual_info: list[float | None]
    data_uncertainty: list[float | None]
    target: list[str | None]


class WristSeries(BaseModel):
    t: list[float]
    commanded: list[float | None]
    actual: list[float | None]


class AutonomyChange(BaseModel):
    t: float
    state: str
    reason: str | None


class KeyPress(BaseModel):
    t: float
    type: str
    key: str | None
    source: str | None


class StudyMark(BaseModel):
    t: float
    kind: str
    session_t: float
    data: dict[str, Any]


class UndoneMark(StudyMark):
    undone_t: float = Field(description="when the undo that cancelled it came (file seconds)")


class RecordingTimeline(BaseModel):
    """``GET /api/sessions/{id}/recordings/{n}/timeline``: every series on seconds since
    the recording's first message (``server/recording/review.py``)."""

    file: str
    start_ns: int
    duration_s: float
    complete: bool = Field(description="the file was closed (false: cut short, repairable)")
    frames: list[float] = Field(description="times of the camera frames")
    estimate: EstimateSeries
    wrist: WristSeries
    autonomy: list[AutonomyChange]
    keys: list[KeyPress]
    marks: list[StudyMark] = Field(description="the session's live marks (undone ones left out)")
    undone_marks: list[UndoneMark] = Field(description="marks an undo cancelled")
    counting_errors: list[StudyMark] = Field(description="live counting errors")


#: Models the browser uses (``server/wire/tsgen.py`` generates their TypeScript types).
API_MODELS: tuple[type[BaseModel], ...] = (
    RecordingState,
    EstimateSeries,
    WristSeries,
    AutonomyChange,
    KeyPress,
    StudyMark,
    UndoneMark,
    RecordingTimeline,
)


def _recording(conn: HTTPConnection) -> Any:
    rec = getattr(conn.app.state, "recording", None)
    if rec is None:
        raise HTTPException(409, "this server does not record (it was started without it)")
    return rec


@router.get("/recording", response_model=RecordingState)
def recording_state(conn: HTTPConnection, user: CurrentUser) -> RecordingState:
    """What the console is recording now."""
    rec = getattr(conn.app.state, "recording", None)
    if rec is None:
        return RecordingState(
            available=False,
            recording=False,
            file=None,
            session_id=None,
            free_run=False,
            dropped=0,
        )
    return RecordingState(**rec.state())


@router.put("/recording", response_model=RecordingState)
async def toggle_recording(
    conn: HTTPConnection, body: RecordingToggle, user: Writer, auth: AuthDep
) -> RecordingState:
    """Record free runs from now on (or stop). Study sessions are always recorded."""
    rec = _recording(conn)
    try:
        await run_in_threadpool(rec.set_free_run, body.free_run)
    except OSError as e:
        raise HTTPException(409, f"cannot record: {e}") from None
    await run_in_threadpool(
        auth.audit.write, "recording.toggle", user.username, free_run=body.free_run
    )
    return RecordingState(**rec.state())


def _file(conn: HTTPConnection, study: StudyService, sid: int, n: int) -> Path:
    folder = getattr(conn.app.state, "recordings_dir", None)
    if folder is None:
        raise HTTPException(404, "this server keeps no recordings")
    try:
        names = study.session(sid, events=False).recordings
    except NotFound as e:
        raise HTTPException(404, str(e)) from None
    if not 0 <= n < len(names):
        raise HTTPException(404, f"session {sid} has {len(names)} recording(s); no number {n}")
    base = Path(folder).resolve()
    path = (base / names[n]).resolve()
    if base not in path.parents or not path.is_file():
        raise HTTPException(404, f"the recording {names[n]} of session {sid} is not on this server")
    return path


@sessions.get("/sessions/{sid}/recordings/{n}")
def download(conn: HTTPConnection, sid: DbId, n: RecordingNo, study: StudyDep) -> FileResponse:
    path = _file(conn, study, sid, n)
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@sessions.get("/sessions/{sid}/recordings/{n}/timeline")
async def timeline(
    conn: HTTPConnection, sid: DbId, n: RecordingNo, study: StudyDep
) -> RecordingTimeline:
    from server.recording.review import timeline as build

    path = await run_in_threadpool(_file, conn, study, sid, n)
    try:
        out: dict[str, Any] = await run_in_threadpool(build, path)
    except UserError as e:
        raise HTTPException(422, str(e)) from None
    return RecordingTimeline.model_validate({**out, "file": path.name})


@sessions.get("/sessions/{sid}/recordings/{n}/frame")
async def frame(
    conn: HTTPConnection,
    sid: DbId,
    n: RecordingNo,
    study: StudyDep,
    t: Annotated[
        float, Query(ge=0.0, le=1e6, description="seconds since the recording began")
    ] = 0.0,
) -> Response:
    from server.recording.review import frame_at

    path = await run_in_threadpool(_file, conn, study, sid, n)
    try:
        data, fmt = await run_in_threadpool(frame_at, path, t)
    except UserError as e:
        raise HTTPException(422, str(e)) from None
    return Response(
        data, media_type=f"image/{fmt}", headers={"Cache-Control": "private, max-age=3600"}
    )


router.include_router(sessions)
