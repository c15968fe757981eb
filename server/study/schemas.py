"""Pydantic models of the study REST API (``/api/participants``, ``/api/sessions``,
``/api/results``); see docs/study.md."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.wire.vocabulary import Mode

SessionStatus = Literal["scheduled", "running", "completed", "incomplete", "interrupted", "redone"]


class ParticipantCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    code: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1)
    notes: str = Field(default="", max_length=1000)


class ParticipantUpdate(BaseModel):
    """A partial edit of a participant: omitted fields keep their value."""

    model_config = ConfigDict(extra="forbid")
    code: str | None = Field(
        default=None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$"
    )
    notes: str | None = Field(default=None, max_length=1000)


class Instruction(BaseModel):
    """What the operator screen shows: which object goes to which mark."""

    step: int  # 0..5
    of: int  # 6
    object: str
    grasp_angle_deg: float
    from_mark: str
    to_mark: str
    text: str


class SessionSummary(BaseModel):
    id: int
    participant_id: int = Field(ge=1, le=2**63 - 1)
    ordinal: int
    attempt: int
    mode: Mode
    set_index: int
    permutation: list[int]
    near_row: list[str]  # the objects on N1 N2 N3 (left to right) at the start
    start_number: int
    status: SessionStatus
    started_at: dt.datetime | None
    stopped_at: dt.datetime | None
    duration_s: float | None  # session time of the sixth mark (the session's time)
    stop_s: float | None  # session time when Stop was pressed
    counting_errors: int
    marks: int
    recordings: list[str] = []  # MCAP files of the session (docs/recording.md), in order


class Participant(BaseModel):
    id: int
    code: str
    index: int
    seed: int
    first_mode: Mode
    notes: str
    created_at: dt.datetime
    completed: int  # completed sessions (of 24)
    total: int


class ParticipantDetail(Participant):
    schedule: list[SessionSummary]  # every attempt, in schedule order
    next_session: SessionSummary | None


class SessionStart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    participant_id: int = Field(ge=1, le=2**63 - 1)
    #: start although the console cannot record (audited; the session's record says so)
    without_recording: bool = False


class CountingErrorIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    note: str = Field(default="", max_length=500)


class NoteIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    note: str = Field(max_length=500)


class CountingError(BaseModel):
    """A counting error that is not undone, with its newest note."""

    seq: int  # the counting_error event
    t: float
    note: str


class Event(BaseModel):
    seq: int
    t: float
    wall: dt.datetime
    kind: str
    data: dict[str, Any]


class Split(BaseModel):
    step: int
    t: float  # session time of the mark
    split_s: float  # since the previous mark (or the start)


class SessionDetail(SessionSummary):
    participant_code: str
    instruction: Instruction | None  # None when all six actions are marked
    splits: list[Split]  # the live marks (undone ones left out)
    counting_error_list: list[CountingError]
    can_undo: bool  # running, with a mark or counting error to undo
    events: list[Event]
    counting: list[int]  # the first numbers of the dual task


class ResultRow(BaseModel):
    participant_id: int = Field(ge=1, le=2**63 - 1)
    participant_code: str
    mode: Mode
    n: int  # completed sessions
    n_used: int  # after dropping the highest and lowest
    mean_s: float | None
    sd_s: float | None
    times_s: list[float]  # all completed session times, schedule order


class ParticipantResult(BaseModel):
    participant_id: int = Field(ge=1, le=2**63 - 1)
    participant_code: str
    shared: ResultRow
    manual: ResultRow
    improvement_pct: float | None  # (manual − shared) / manual × 100


class Results(BaseModel):
    participants: list[ParticipantResult]
    overall_improvement_pct: float | None


#: The models of the study API that the browser uses (``server.wire.tsgen`` generates them).
API_MODELS: tuple[type[BaseModel], ...] = (
    ParticipantCreate,
    ParticipantUpdate,
    Instruction,
    SessionSummary,
    Participant,
    ParticipantDetail,
    SessionStart,
    CountingErrorIn,
    NoteIn,
    CountingError,
    Event,
    Split,
    SessionDetail,
    ResultRow,
    ParticipantResult,
    Results,
)

#: Literal type aliases of the study API exported to TypeScript.
API_ALIASES: dict[str, Any] = {"Mode": Mode, "SessionStatus": SessionStatus}
