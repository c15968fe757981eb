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


def _raw_exchange(s: Any, head: bytes, body: bytes = b"") -> bytes:
    """Send ``head`` (request line and headers) and ``body``; the server's answer (head
    and its ``content-length`` of body)."""
    import socket

    port = int(s.url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head + b"\r\n" + body)
        out = b""
        while b"\r\n\r\n" not in out:
            chunk = sock.recv(65536)
            assert chunk, f"closed without an answer: {out!r}"
            out += chunk
        top, rest = out.split(b"\r\n\r\n", 1)
        length = next(
            int(line.split(b":", 1)[1])
            for line in top.split(b"\r\n")
            if line.lower().startswith(b"content-length:")
        )
        while len(rest) < length:
            chunk = sock.recv(65536)
            assert chunk, "closed mid-answer"
            rest += chunk
        return top + b"\r\n\r\n" + rest


def test_a_huge_login_body_is_refused_before_it_is_read(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    # 100 MiB announced, a few bytes sent: the answer comes without waiting for the rest.
    head = (
        b"POST /api/login HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n"
        b"content-length: %d\r\n" % (100 * 1024 * 1024)
    )
    got = _raw_exchange(s, head, b'{"username": "')
    assert got.startswith(b"HTTP/1.1 413 "), got[:200]


def test_a_chunked_body_over_the_route_limit_is_413(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()

    def chunks() -> Any:
        yield b'{"username": "op", "password": "'
        for _ in range(8):
            yield b"x" * 1024
        yield b'"}'

    r = httpx.post(
        f"{s.url}/api/login", content=chunks(), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413
    # Under the limit, the same route answers as usual.
    assert (
        httpx.post(f"{s.url}/api/login", json={"username": "op", "password": "x"}).status_code
        == 401
    )


def test_an_oversized_handover_is_not_echoed(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    long = "a" * 50_000  # within the 64 KiB body limit, over the 64-character username
    r = s.http.post(f"{s.url}/api/lease/handover", json={"to": long})
    assert r.status_code == 422 and len(r.content) < 1000 and long[:100] not in r.text
    r = s.http.post(f"{s.url}/api/lease/handover", json={"to": "a" * 100_000})
    assert r.status_code == 413 and len(r.content) < 1000
