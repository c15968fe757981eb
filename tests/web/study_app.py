"""The real console app with access control and study storage, served on 127.0.0.1
for the dashboard and sign-in browser tests.

Devices and recognizer are the deterministic stand-ins of :mod:`tests.web.stand_ins`;
the database is a fresh SQLite file per test with three accounts (one per role the
tests need). Nothing here waits by sleeping.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from core.errors import UserError
from server.app import ServerThread, create_app
from server.auth.service import Auth
from server.db.engine import open_database, sqlite_url
from server.routes.study import attach_study
from server.runtime.console import Console
from server.runtime.telemetry import Snapshot
from server.settings import ConsoleConfig
from server.study.schemas import ParticipantCreate
from server.study.service import StudyService
from server.wire.protocol import KeyDown, KeyUp
from tests.web.stand_ins import (
    TARGETS,
    DemoArm,
    DemoRecognizer,
    LaggingBus,
    SyntheticCamera,
)

# How long a wait for the page may take: a bound, not a timing claim. Generous, so that a
# loaded 2-core machine (a full run beside other work) never fails a correct page.
TIMEOUT_MS = 15_000

#: username → (password, role)
USERS: dict[str, tuple[str, str]] = {
    "clara": ("clinician-pass-1", "clinician"),
    "otto": ("observer-pass-1", "observer"),
    "olga": ("operator-pass-1", "operator"),
}


class SteppedClock:
    """Monotonic time plus an offset a test adds to, so sessions can "last" seconds
    without anyone waiting for them."""

    def __init__(self) -> None:
        self.offset = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.offset

    def advance(self, s: float) -> None:
        self.offset += s


@dataclass
class StudyServed:
    url: str
    auth: Auth
    study: StudyService
    console: Console
    clock: SteppedClock
    clients: list[httpx.Client] = field(default_factory=list)
    recording: Any = None  # the ConsoleRecording, with recordings_dir

    def api(self, username: str = "clara") -> httpx.Client:
        """An HTTP client signed in as ``username`` (bearer token)."""
        password = USERS[username][0]
        c = httpx.Client(base_url=self.url, timeout=10.0)
        r = c.post("/api/login", json={"username": username, "password": password})
        r.raise_for_status()
        c.headers["Authorization"] = f"Bearer {r.json()['token']}"
        self.clients.append(c)
        return c


def _console() -> Console:
    arm = DemoArm(reach_s=1.0)

    def load(model: str) -> DemoRecognizer:
        raise UserError(f"no trained {model} model")

    return Console(
        ConsoleConfig.model_validate(
            {"viser": False, "rate_hz": 30.0, "threshold": 0.5, "suspend_s": 3.0}
        ),
        camera=SyntheticCamera(),
        bus=LaggingBus(),
        recognizer=DemoRecognizer(arm, p=0.8),
        load_recognizer=load,
        targets=TARGETS,
        arm=arm,
        trajectory=lambda slot, rng: slot,
    )


@contextlib.contextmanager
def study_served(
    web_dist: Path, db_path: Path, *, recordings_dir: Path | None = None
) -> Iterator[StudyServed]:
    """Console + auth + study on one SQLite file, served by uvicorn on 127.0.0.1; with
    ``recordings_dir`` every session is recorded there (docs/recording.md)."""
    db = open_database(sqlite_url(db_path))
    auth = Auth(db)
    for name, (password, role) in USERS.items():
        if auth.users.get(name) is None:
            auth.add_user(name, password, role, by=None)
    clock = SteppedClock()
    study = StudyService(db, clock=clock)
    console = _console()
    app = create_app(console, auth=auth, web_dist=web_dist)
    attach_study(app, study)
    recording = None
    if recordings_dir is not None:
        from server.recording.setup import build_recording

        cfg = console.config.model_copy(update={"recordings_dir": recordings_dir})
        recording = build_recording(console, cfg, study=study, auth=auth)
        app.state.recordings_dir = recordings_dir
        app.state.recording = recording
    server = ServerThread(app, host="127.0.0.1", port=0)
    console.start()
    server.start()
    s = StudyServed(server.url, auth, study, console, clock, recording=recording)
    try:
        yield s
    finally:
        for c in s.clients:
            c.close()
        server.stop()
        if recording is not None:
            recording.close()
        console.stop()
        study.close()
        db.close()


def run_session(
    study: StudyService, clock: SteppedClock, participant_id: int, seconds: float
) -> int:
    """Run the participant's next session to completion through the service: six
    marks, ``seconds`` of session time. Returns its id."""
    sid = study.start_next(participant_id).id
    for _ in range(6):
        clock.advance(seconds / 6)
        study.mark(sid)
    study.stop(sid)
    return sid


def sign_in(page: Any, base_url: str, username: str, next_path: str = "/") -> None:
    """Sign in through the login page and land on ``next_path``."""
    from playwright.sync_api import expect

    page.goto(f"{base_url}/login.html?next={next_path}")
    page.get_by_test_id("login-username").fill(username)
    page.get_by_test_id("login-password").fill(USERS[username][0])
    page.get_by_test_id("login-submit").click()
    expect(page.get_by_test_id("nav-user")).to_have_text(username, timeout=TIMEOUT_MS)


def record_session(served: StudyServed, ticks: int = 60) -> int:
    """A study session of ``ticks`` control-loop ticks with a key press and a mark."""
    seen = [0]
    enough = threading.Event()
    halfway = threading.Event()

    def count(snap: Snapshot) -> None:
        seen[0] += 1
        if seen[0] >= ticks // 2:
            halfway.set()
        if seen[0] >= ticks:
            enough.set()

    p = served.study.create_participant(ParticipantCreate(code="P01"))
    sid = served.study.start_next(p.id).id
    served.console.tick_listeners.append(count)
    try:
        assert halfway.wait(10)
        served.console.control(KeyDown(type="keydown", key="left"), source="pw")
        served.console.control(KeyUp(type="keyup", key="left"), source="pw")
        served.study.mark(sid)
        assert enough.wait(10)
    finally:
        served.console.tick_listeners.remove(count)
    served.study.stop(sid)
    served.study.flush()
    return sid
