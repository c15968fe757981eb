"""The console app serves the study API: a session started there switches the console
to the session's mode and the recorder records the console's ticks into it."""

from __future__ import annotations

from fastapi.testclient import TestClient

from server.app import create_app
from server.db.engine import Database
from server.routes.study import attach_study
from server.study.service import StudyService
from tests.server.conftest import make_console
from tests.server.study.conftest import USERS, FakeClock, add_users


def test_console_app_runs_a_session_in_its_mode(
    db: Database, service: StudyService, clock: FakeClock
) -> None:
    console, _arm = make_console(mode="shared")
    console.loop.clock = clock
    app = create_app(console, auth=add_users(db))
    attach_study(app, service)
    try:
        with TestClient(app) as c:
            r = c.post("/api/login", json={"username": "clara", "password": USERS["clara"][0]})
            c.headers["Authorization"] = f"Bearer {r.json()['token']}"
            c.post("/api/participants", json={"code": "P00"})  # index 0: shared first
            pid = c.post("/api/participants", json={"code": "P01"}).json()["id"]  # manual
            s = c.post("/api/sessions", json={"participant_id": pid}).json()
            assert s["mode"] == "manual"
            assert console.get_settings().mode == "manual"
            assert console.unit.config.mode == "manual"
            for _ in range(5):
                clock.advance(0.25)
                console.loop.run_once()
            c.post(f"/api/sessions/{s['id']}/stop")
            kinds = [e["kind"] for e in c.get(f"/api/sessions/{s['id']}").json()["events"]]
    finally:
        console.loop.close_devices()
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert "settings" in kinds and "wrist" in kinds and "estimate" in kinds


def test_mode_theta_and_model_cannot_change_while_a_session_runs(
    db: Database, service: StudyService, clock: FakeClock
) -> None:
    """A session switched to manual part-way (or given another θ or model) would count
    as its protocol's condition: the console refuses the change while it runs, audits the
    refusal, and allows it again after Stop."""
    console, _arm = make_console(mode="manual")
    console.loop.clock = clock
    auth = add_users(db)
    app = create_app(console, auth=auth)
    attach_study(app, service)
    try:
        with TestClient(app) as c:
            r = c.post("/api/login", json={"username": "clara", "password": USERS["clara"][0]})
            c.headers["Authorization"] = f"Bearer {r.json()['token']}"
            pid = c.post("/api/participants", json={"code": "P00"}).json()["id"]  # shared first
            s = c.post("/api/sessions", json={"participant_id": pid}).json()
            assert s["mode"] == "shared" and console.get_settings().mode == "shared"
            before = c.get("/api/settings").json()
            for change in ({"mode": "manual"}, {"threshold": 0.7}, {"model": "bgru"}):
                r = c.put("/api/settings", json=change)
                assert r.status_code == 409, change
                assert "P00 #1 (shared control) is running" in r.json()["detail"]
                assert "Stop the session" in r.json()["detail"]
            assert c.get("/api/settings").json() == before
            assert console.unit.config.mode == "shared"
            # the value already in force is no change: accepted
            assert c.put("/api/settings", json={"mode": "shared"}).status_code == 200
            for _ in range(6):
                c.post(f"/api/sessions/{s['id']}/mark")
            done = c.post(f"/api/sessions/{s['id']}/stop").json()
            assert done["status"] == "completed"
            r = c.put("/api/settings", json={"mode": "manual"})
            assert r.status_code == 200 and r.json()["mode"] == "manual"
    finally:
        console.loop.close_devices()
    refused = auth.audit.entries(action="settings.refused")[::-1]  # oldest first
    assert [(e.detail or {})["wanted"] for e in refused] == [
        {"mode": "manual"},
        {"threshold": 0.7},
        {"model": "bgru"},
    ]
