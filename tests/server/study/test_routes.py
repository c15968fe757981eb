"""REST round trip of the study API through a real FastAPI app (TestClient)."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from server.cli.study import study_app
from server.db.engine import Database
from server.study.service import StudyService
from tests.server.study.conftest import USERS, FakeClock, add_users


def _login(c: TestClient, name: str) -> None:
    r = c.post("/api/login", json={"username": name, "password": USERS[name][0]})
    r.raise_for_status()
    c.headers["Authorization"] = f"Bearer {r.json()['token']}"


@pytest.fixture
def app(service: StudyService, db: Database) -> object:
    return study_app(service, add_users(db))


@pytest.fixture
def client(app: object) -> Iterator[TestClient]:
    with TestClient(app) as c:  # type: ignore[arg-type]
        _login(c, "clara")
        yield c


def test_access_control(app: object) -> None:
    with TestClient(app) as c:  # type: ignore[arg-type]
        assert c.get("/api/participants").status_code == 401
        _login(c, "clara")
        assert c.post("/api/participants", json={"code": "P01"}).status_code == 201
    for name in ("otto", "olga"):  # observers and operators read, do not write
        with TestClient(app) as c:  # type: ignore[arg-type]
            _login(c, name)
            assert c.get("/api/participants").status_code == 200
            assert c.get("/api/results").status_code == 200
            r = c.post("/api/sessions", json={"participant_id": 1})
            assert r.status_code == 403 and "clinician" in r.json()["detail"]
            assert c.post("/api/participants", json={"code": "P02"}).status_code == 403


def test_rest_round_trip(client: TestClient, clock: FakeClock) -> None:
    r = client.post("/api/participants", json={"code": "P01", "seed": 3})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    assert len(r.json()["schedule"]) == 24
    assert client.post("/api/participants", json={"code": "P01"}).status_code == 409
    assert client.post("/api/participants", json={"code": "bad code!"}).status_code == 422
    assert [p["code"] for p in client.get("/api/participants").json()] == ["P01"]
    assert client.get("/api/participants/42").status_code == 404

    # two completed sessions of each mode are enough for a result row
    done = 0
    while done < 24:
        r = client.post("/api/sessions", json={"participant_id": pid})
        assert r.status_code == 201, r.text
        s = r.json()
        assert s["instruction"]["step"] == 0
        assert client.get("/api/sessions/current").json()["id"] == s["id"]
        for _ in range(6):
            clock.advance(3.0 if s["mode"] == "shared" else 4.0)
            assert client.post(f"/api/sessions/{s['id']}/mark").status_code == 200
        if done == 0:
            r = client.post(f"/api/sessions/{s['id']}/counting-error", json={"note": "x"})
            assert r.json()["counting_errors"] == 1
            assert client.post(f"/api/sessions/{s['id']}/counting-error").status_code == 200
        r = client.post(f"/api/sessions/{s['id']}/stop")
        assert r.status_code == 200 and r.json()["status"] == "completed"
        done += 1
    assert client.get("/api/sessions/current").json() is None
    assert client.post(f"/api/sessions/{s['id']}/mark").status_code == 409
    assert client.post(f"/api/sessions/{s['id']}/resume").status_code == 409
    assert client.post("/api/sessions", json={"participant_id": pid}).status_code == 409

    detail = client.get(f"/api/sessions/{s['id']}").json()
    assert [e["kind"] for e in detail["events"]][:2] == ["start", "mark"]
    assert len(detail["splits"]) == 6

    res = client.get("/api/results").json()
    row = res["participants"][0]
    assert row["shared"]["mean_s"] == pytest.approx(18.0)
    assert row["manual"]["mean_s"] == pytest.approx(24.0)
    assert row["improvement_pct"] == pytest.approx(25.0)
    text = client.get("/api/results.csv")
    assert text.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(text.text)))
    assert [r["mode"] for r in rows] == ["shared", "manual"]
    assert client.get("/api/results/plot").json()["manual_mean_s"] == [pytest.approx(24.0)]

    redo = client.post(f"/api/sessions/{s['id']}/redo")
    assert redo.status_code == 201 and redo.json()["attempt"] == 1
    assert client.get(f"/api/participants/{pid}").json()["completed"] == 23


def test_without_accounts_or_store_the_api_says_so(db: Database) -> None:
    from fastapi import FastAPI

    from server.routes import auth as auth_routes
    from server.routes.study import router

    app = FastAPI()
    app.include_router(router)
    with TestClient(app) as c:
        r = c.get("/api/participants")
    assert r.status_code == 503 and "accounts" in r.json()["detail"]
    app.state.auth = add_users(db)
    app.include_router(auth_routes.router)
    with TestClient(app) as c:
        _login(c, "otto")
        r = c.get("/api/participants")
    assert r.status_code == 503 and "not enabled" in r.json()["detail"]


def test_undo_notes_and_participant_edits_over_rest(
    app: object, client: TestClient, clock: FakeClock
) -> None:
    pid = client.post("/api/participants", json={"code": "P01", "seed": 3}).json()["id"]
    r = client.patch(f"/api/participants/{pid}", json={"notes": "left-handed"})
    assert r.status_code == 200 and r.json()["notes"] == "left-handed"
    assert client.patch(f"/api/participants/{pid}", json={"code": "no way!"}).status_code == 422
    assert client.patch(f"/api/participants/{pid}", json={"seed": 4}).status_code == 422
    sid = client.post("/api/sessions", json={"participant_id": pid}).json()["id"]
    assert client.post(f"/api/sessions/{sid}/undo").status_code == 409
    clock.advance(2.0)
    client.post(f"/api/sessions/{sid}/mark")
    r = client.post(f"/api/sessions/{sid}/undo")
    assert r.status_code == 200 and r.json()["marks"] == 0 and r.json()["splits"] == []
    err = client.post(f"/api/sessions/{sid}/counting-error", json={"note": "85"}).json()
    seq = err["counting_error_list"][0]["seq"]
    r = client.put(f"/api/sessions/{sid}/counting-errors/{seq}/note", json={"note": "85, 81"})
    assert r.status_code == 200 and r.json()["counting_error_list"][0]["note"] == "85, 81"
    r = client.put(f"/api/sessions/{sid}/counting-errors/0/note", json={"note": "x"})
    assert r.status_code == 404
    r = client.post(f"/api/sessions/{sid}/stop")
    assert r.json()["status"] == "incomplete" and r.json()["duration_s"] is None
    assert client.post(f"/api/sessions/{sid}/redo").status_code == 201
    with TestClient(app) as c:  # type: ignore[arg-type]
        _login(c, "otto")
        assert c.patch(f"/api/participants/{pid}", json={"notes": ""}).status_code == 403
        assert (
            c.put(f"/api/sessions/{sid}/counting-errors/{seq}/note", json={"note": ""}).status_code
            == 403
        )
