"""Bad input over real HTTP and a real WebSocket: a clear 4xx or a refusing ack, never a
5xx or a dropped connection, and nothing changes."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect

from server.routes.study import attach_study
from server.study.service import StudyService
from server.wire.protocol import ControlAck
from tests.server.auth.helpers import bearer, login_token

HUGE = "99999999999999999999"


def _put_raw(s: Any, body: str) -> httpx.Response:
    return s.http.put(
        f"{s.url}/api/settings", content=body, headers={"content-type": "application/json"}
    )


@pytest.mark.parametrize(
    "body",
    [
        '{"threshold": NaN}',
        '{"threshold": Infinity}',
        '{"threshold": -Infinity}',
        '{"threshold": 1e400}',
        '{"suspend_s": NaN}',
        '{"threshold": true}',
        '{"threshold": "0.5"}',
        '{"threshold": [0.5]}',
    ],
)
def test_non_finite_or_non_numeric_settings_are_422_and_change_nothing(serve, body) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    before = s.http.get(f"{s.url}/api/settings").json()
    r = _put_raw(s, body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][-1] in ("threshold", "suspend_s")
    assert s.http.get(f"{s.url}/api/settings").json() == before


@pytest.mark.parametrize(
    ("body", "says"),
    [
        ({"threshold": 1.5}, "θ must be between 0 and 1, got 1.5"),
        ({"threshold": -0.3}, "θ must be between 0 and 1, got -0.3"),
        ({"suspend_s": 100}, "override hold must be between 0 and 60 s"),
    ],
)
def test_out_of_range_settings_are_refused_with_the_range_not_clamped(serve, body, says) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    r = s.http.put(f"{s.url}/api/settings", json=body)
    assert r.status_code == 422
    assert says in r.json()["detail"][0]["msg"]
    assert s.http.get(f"{s.url}/api/settings").json()["threshold"] == 0.5
    ok = s.http.put(f"{s.url}/api/settings", json={"threshold": 1})  # an integer is a number
    assert ok.status_code == 200 and ok.json()["threshold"] == 1.0


def test_huge_ids_are_404_or_422_not_500(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    attach_study(s.server.server.config.app, StudyService(s.auth.db))
    clin = httpx.Client(headers=bearer(login_token(s.auth, "clin")), timeout=30)
    admin = httpx.Client(headers=bearer(login_token(s.auth, "admin")), timeout=30)
    try:
        for method, path in [
            ("GET", f"/api/participants/{HUGE}"),
            ("GET", f"/api/sessions/{HUGE}"),
            ("POST", f"/api/sessions/{HUGE}/mark"),
            ("POST", f"/api/sessions/{HUGE}/stop"),
            ("POST", f"/api/sessions/{HUGE}/counting-error"),
            ("POST", f"/api/sessions/{HUGE}/resume"),
            ("POST", f"/api/sessions/{HUGE}/redo"),
            ("GET", "/api/participants/9223372036854775807"),
        ]:
            r = clin.request(method, f"{s.url}{path}")
            assert r.status_code in (404, 422), (path, r.status_code, r.text)
        r = clin.post(f"{s.url}/api/sessions", json={"participant_id": int(HUGE)})
        assert r.status_code == 422, r.text
        r = admin.get(f"{s.url}/api/audit", params={"before_id": HUGE})
        assert r.status_code == 422, r.text
    finally:
        clin.close()
        admin.close()


def test_bad_control_frames_get_a_refusal_and_keep_the_socket(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    bad: list[str | bytes] = [
        json.dumps({"type": "scripted_run", "seed": -1}),
        json.dumps({"type": "scripted_run", "seed": int(HUGE)}),
        json.dumps({"type": "scripted_run", "targets": [0] * 1_000}),
        json.dumps({"type": "select_target", "target": int(HUGE)}),
        json.dumps({"type": "select_target", "target": True}),
        json.dumps({"type": "select_target", "target": 1.0}),
        json.dumps({"type": "scripted_run", "count": "6"}),
        b"\x00\x01binary",
        "x" * 100_000,
        "{not json",
    ]

    async def main() -> None:
        async with connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl:
            for frame in bad:
                await ctl.send(frame)
                ack = ControlAck.model_validate_json(await ctl.recv())
                assert not ack.ok and ack.error, frame[:60]
            await ctl.send(json.dumps({"type": "scripted_run", "targets": [0, 1]}))
            ack = ControlAck.model_validate_json(await ctl.recv())
            assert ack.ok, ack.error

    asyncio.run(main())
