"""A study session's timeline: the running session's bookkeeping, the live (not undone)
marks and counting errors of a recorded event list, and the seeds of a participant's
dual-task start numbers. Pure functions of their inputs; the service stores the events.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from server.study.models import SessionEvent
from server.study.protocol import START_NUMBER_RANGE


@dataclass
class RunningSession:
    session_id: int
    participant_id: int
    t0: float  # service clock at start/resume
    offset: float  # session time already elapsed before t0 (resume)
    seq: int  # next event sequence number
    mode: str
    mark_times: list[float] = field(default_factory=list)  # live marks' session times
    # (seq, kind) of the live marks and counting errors, newest last: what undo cancels
    undoable: list[tuple[int, str]] = field(default_factory=list)
    closed: bool = False  # set on the writer thread by the stop job

    @property
    def marks(self) -> int:
        return len(self.mark_times)

    @property
    def last_mark_t(self) -> float:
        return self.mark_times[-1] if self.mark_times else 0.0


#: Event kinds an undo can cancel.
UNDOABLE: tuple[str, ...] = ("mark", "counting_error")


@dataclass(frozen=True)
class LiveEvents:
    """A session's marks and counting errors with the undone ones left out, and the
    newest note of each counting error."""

    marks: list[SessionEvent]
    errors: list[SessionEvent]
    notes: dict[int, str]

    @property
    def undoable(self) -> list[tuple[int, str]]:
        both = sorted([*self.marks, *self.errors], key=lambda e: e.seq)
        return [(e.seq, e.kind) for e in both]


def live_events(events: Sequence[SessionEvent]) -> LiveEvents:
    """Replay ``events`` (in ``seq`` order): undo events cancel the event they name."""
    undone = {
        int(e.data["undoes"])
        for e in events
        if e.kind == "undo" and isinstance(e.data.get("undoes"), int)
    }
    marks = [e for e in events if e.kind == "mark" and e.seq not in undone]
    errors = [e for e in events if e.kind == "counting_error" and e.seq not in undone]
    notes = {e.seq: str(e.data.get("note", "")) for e in errors}
    for e in events:
        target = e.data.get("for_seq") if e.kind == "note" else None
        if isinstance(target, int) and target in notes:
            notes[target] = str(e.data.get("note", ""))
    return LiveEvents(marks, errors, notes)


def default_seed(code: str) -> int:
    """The seed of a participant created without one (recorded in the row)."""
    return zlib.crc32(code.encode()) & 0x7FFFFFFF


def redo_start_number(seed: int, index: int, ordinal: int, attempt: int) -> int:
    """A fresh dual-task start number for attempt ``attempt`` of a schedule slot."""
    lo, hi = START_NUMBER_RANGE
    rng = np.random.default_rng([seed, index, ordinal, attempt, 1])
    return int(rng.integers(lo, hi + 1))
