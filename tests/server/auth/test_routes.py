"""Access control over real HTTP and WebSockets (uvicorn on 127.0.0.1)."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.auth.deps import COOKIE
from server.wire.protocol import ControlAck
from tests.server.auth.helpers import ACCOUNTS, bearer, login_token

REST = [
    ("GET", "/api/health"),
    ("GET", "/api/settings"),
    ("PUT", "/api/settings"),
    ("GET", "/api/camera.jpg"),
    ("GET", "/api/camera.mjpg"),
    ("GET", "/api/me"),
    ("GET", "/api/lease"),
    ("POST", "/api/lease/request"),
    ("POST", "/api/lease/release"),
    ("POST", "/api/lease/handover"),
    ("POST", "/api/logout"),
    ("GET", "/api/audit"),
]


def _actions(s: Any) -> list[str]:
    return [e.action for e in reversed(s.auth.audit.entries(limit=1000))]


async def _close_code(url: str, **kw: Any) -> int | None:
    async with connect(url, **kw) as ws:
        try:
            await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed as e:
            return e.rcvd.code if e.rcvd else None
    return None


async def _send(ctl: ClientConnection, msg: dict[str, Any]) -> ControlAck:
    await ctl.send(json.dumps(msg))
    return ControlAck.model_validate_json(await ctl.recv())


def test_unauthenticated_rest_is_401(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    for method, path in REST:
        r = httpx.request(method, f"{s.url}{path}", json={})
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["www-authenticate"] == "Bearer"
    bad = httpx.get(f"{s.url}/api/health", headers=bearer(s.token + "x"))
    assert bad.status_code == 401
    # The login page's static files and the API docs stay reachable.
    assert httpx.get(f"{s.url}/").status_code == 200


def test_unauthenticated_and_forged_websockets_are_closed_4401(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()

    async def main() -> None:
        for path in ("/ws/telemetry", "/ws/control", "/ws/camera"):
            assert await _close_code(f"{s.ws}{path}") == 4401
            assert await _close_code(f"{s.ws}{path}?access_token=forged.token") == 4401
        # A query token works as well as the header.
        async with connect(f"{s.ws}/ws/telemetry?access_token={s.token}") as ws:
            assert json.loads(await ws.recv())["type"] == "hello"

    asyncio.run(main())


def test_observer_watches_but_cannot_control_or_change_settings(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(user="obs")
    before = s.http.get(f"{s.url}/api/settings").json()
    r = s.http.put(f"{s.url}/api/settings", json={"threshold": 0.9})
    assert r.status_code == 403
    assert s.http.get(f"{s.url}/api/settings").json() == before
    assert s.console.unit.config.threshold == before["threshold"]
    assert s.http.post(f"{s.url}/api/lease/request").status_code == 403
    assert s.http.get(f"{s.url}/api/audit").status_code == 403
    assert s.http.get(f"{s.url}/api/camera.jpg").status_code == 200
    me = s.http.get(f"{s.url}/api/me").json()
    assert me["role"] == "observer" and not me["can_control"]

    async def main() -> None:
        assert await _close_code(f"{s.ws}/ws/control", additional_headers=s.headers) == 4403
        async with connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel:
            assert json.loads(await tel.recv())["type"] == "hello"
            assert json.loads(await tel.recv())["type"] == "telemetry"
        async with connect(f"{s.ws}/ws/camera", additional_headers=s.headers) as cam:
            assert (await cam.recv())[:2] == b"\xff\xd8"

    asyncio.run(main())
    assert s.auth.lease.state.holder is None


def test_only_the_lease_holder_controls_and_handover_moves_it(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(heartbeat_timeout_s=5.0)  # logged in as op
    op2 = bearer(login_token(s.auth, "op2"))

    async def main() -> None:
        async with connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl1:
            # The first controller took the free lease on connecting; its first ack says
            # so before the second one connects (the server's two handlers would race).
            assert (await _send(ctl1, {"type": "heartbeat"})).ok
            async with connect(f"{s.ws}/ws/control", additional_headers=op2) as ctl2:
                await _lease_holder_and_handover(s, ctl1, ctl2, op2)

    asyncio.run(main())
    acts = _actions(s)
    assert acts.count("login.success") == 2
    for a in ("lease.grant", "lease.request", "lease.handover", "lease.release"):
        assert a in acts
    handover = s.auth.audit.entries(action="lease.handover")[0]
    assert handover.username == "op" and handover.detail == {"holder": "op2", "pending": None}


async def _lease_holder_and_handover(s: Any, ctl1: Any, ctl2: Any, op2: dict[str, str]) -> None:
    """op holds the lease: op2 is refused, asks, gets it handed over; the handover
    releases op's key; op2 releases the lease."""
    refused = await _send(ctl2, {"type": "keydown", "key": "left"})
    assert not refused.ok and "op holds the control lease" in (refused.error or "")
    assert s.console.unit.held_keys == frozenset()

    r = httpx.post(f"{s.url}/api/lease/request", headers=op2)
    assert r.json() == {
        "holder": "op",
        "since": r.json()["since"],
        "pending": "op2",
        "you_hold": False,
        "note": None,
    }
    # op2 cannot hand it to itself; the holder hands it over.
    assert httpx.post(f"{s.url}/api/lease/handover", headers=op2, json={}).status_code == 403
    assert (await _send(ctl1, {"type": "keydown", "key": "right"})).ok
    r = s.http.post(f"{s.url}/api/lease/handover", json={})
    assert r.status_code == 200 and r.json()["holder"] == "op2"
    refused = await _send(ctl1, {"type": "heartbeat"})
    assert not refused.ok and "op2 holds" in (refused.error or "")
    assert (await _send(ctl2, {"type": "keydown", "key": "left"})).ok
    # The lease change released the key op was holding (only op2's left is held).
    # The unit sees inputs on the loop thread: wait for it through the telemetry.
    async with connect(f"{s.ws}/ws/telemetry", additional_headers=op2) as tel:
        for _ in range(300):
            await tel.recv()
            if s.console.unit.held_keys == frozenset({"left"}):
                break
        assert s.console.unit.held_keys == frozenset({"left"})

    r = httpx.post(f"{s.url}/api/lease/release", headers=op2)
    assert r.json()["holder"] is None
    assert not (await _send(ctl2, {"type": "heartbeat"})).ok


def test_admin_can_hand_the_lease_to_anyone_who_may_control(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(user="admin")
    op = bearer(login_token(s.auth, "op"))
    assert httpx.post(f"{s.url}/api/lease/request", headers=op).json()["holder"] == "op"
    r = s.http.post(f"{s.url}/api/lease/handover", json={"to": "obs"})
    assert r.status_code == 403 and "observer" in r.json()["detail"]
    r = s.http.post(f"{s.url}/api/lease/handover", json={"to": "nobody-here"})
    assert r.status_code == 404
    r = s.http.post(f"{s.url}/api/lease/handover", json={"to": "clin"})
    assert r.json()["holder"] == "clin"
    audit = s.http.get(f"{s.url}/api/audit", params={"action": "lease.handover"}).json()
    assert audit[0]["username"] == "admin" and audit[0]["detail"]["holder"] == "clin"


def test_login_logout_and_audit(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(user="admin")
    r = httpx.post(f"{s.url}/api/login", json={"username": "op", "password": "wrong-password"})
    assert r.status_code == 401 and COOKIE not in r.cookies
    r = httpx.post(f"{s.url}/api/login", json={"username": "ghost", "password": "whatever!!"})
    assert r.status_code == 401
    with httpx.Client(base_url=s.url) as c:
        r = c.post("/api/login", json={"username": "op", "password": ACCOUNTS["op"][1]})
        assert r.status_code == 200 and r.json()["role"] == "operator"
        cookie = r.headers["set-cookie"].lower()
        assert "httponly" in cookie and "samesite=strict" in cookie
        assert c.get("/api/me").json()["username"] == "op"  # the cookie alone logs in
        assert c.put("/api/settings", json={"threshold": 0.6}).status_code == 200
        token = r.json()["token"]
        assert c.post("/api/logout").status_code == 204
        assert c.get("/api/me").status_code == 401
    assert httpx.get(f"{s.url}/api/me", headers=bearer(token)).status_code == 401  # revoked
    entries = s.http.get(f"{s.url}/api/audit").json()
    acts = [e["action"] for e in reversed(entries)]
    assert acts == [
        "login.success",  # the admin reading the log
        "login.failure",
        "login.failure",
        "login.success",
        "settings.change",
        "logout",
    ]
    change = next(e for e in entries if e["action"] == "settings.change")
    assert change["username"] == "op"
    assert change["detail"] == {"changed": {"threshold": {"from": 0.5, "to": 0.6}}}
    ghost = entries[-3]
    assert ghost["username"] == "ghost" and ghost["detail"]["client"] == "127.0.0.1"


def test_repeated_failures_are_throttled(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    for _ in range(5):
        r = httpx.post(f"{s.url}/api/login", json={"username": "op2", "password": "nope-nope"})
        assert r.status_code == 401
    r = httpx.post(f"{s.url}/api/login", json={"username": "op2", "password": ACCOUNTS["op2"][1]})
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    assert "login.throttled" in _actions(s)


def test_cross_origin_cookie_requests_are_refused(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    host = s.url.split("//", 1)[1]
    jar = {COOKIE: s.token}
    evil = {"Origin": "http://evil.example"}
    r = httpx.put(f"{s.url}/api/settings", json={"threshold": 0.9}, cookies=jar, headers=evil)
    assert r.status_code == 401
    same = {"Origin": f"http://{host}"}
    r = httpx.put(f"{s.url}/api/settings", json={"threshold": 0.9}, cookies=jar, headers=same)
    assert r.status_code == 200

    async def main() -> None:
        cookie = {"Cookie": f"{COOKIE}={s.token}"}
        code = await _close_code(
            f"{s.ws}/ws/control", additional_headers=cookie, origin="http://evil.example"
        )
        assert code == 4401
        async with connect(
            f"{s.ws}/ws/telemetry", additional_headers=cookie, origin=f"http://{host}"
        ) as ws:
            assert json.loads(await ws.recv())["type"] == "hello"

    asyncio.run(main())


def test_disabled_account_is_refused_at_once(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    assert s.http.post(f"{s.url}/api/lease/request").json()["holder"] == "op"
    s.auth.disable_user("op", by="admin")
    assert s.http.get(f"{s.url}/api/me").status_code == 401
    assert s.auth.lease.state.holder is None
    r = httpx.post(f"{s.url}/api/login", json={"username": "op", "password": ACCOUNTS["op"][1]})
    assert r.status_code == 401


def test_one_time_token_logs_in_once(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "index.html").write_text("<html>grasp-web-client</html>")
    s = serve(web_dist=tmp_path)
    user = s.auth.ensure_demo_user()
    token = s.auth.issue_one_time(user)
    with httpx.Client(base_url=s.url) as c:
        r = c.get(f"/?token={token}")
        assert r.status_code == 303 and r.headers["location"] == "/"
        assert r.headers["referrer-policy"] == "no-referrer"
        assert "httponly" in r.headers["set-cookie"].lower()
        assert c.get("/api/me").json() == {
            **c.get("/api/me").json(),
            "username": "demo",
            "role": "admin",
        }
    with httpx.Client(base_url=s.url) as again:
        r = again.get(f"/?token={token}")
        assert r.status_code == 401 and "not valid" in r.text
        assert COOKIE not in again.cookies
        assert again.get("/api/me").status_code == 401
    acts = _actions(s)
    assert "token.issue" in acts and acts[-1] == "login.failure"


def test_junk_login_links_are_throttled_and_write_little(serve) -> None:  # type: ignore[no-untyped-def]
    from server.auth.service import ADDRESS_FAILURES

    s = serve()
    before = s.auth.audit.count()
    with httpx.Client(base_url=s.url) as c:
        codes = [c.get(f"/?token=junk{i}").status_code for i in range(ADDRESS_FAILURES + 5)]
        last = c.get("/?token=junk")
    assert codes == [401] * ADDRESS_FAILURES + [429] * 5
    assert last.status_code == 429 and int(last.headers["retry-after"]) > 0
    assert "Too many invalid login links" in last.text
    acts = _actions(s)[-(s.auth.audit.count() - before) :]
    assert acts == ["login.failure"] * ADDRESS_FAILURES + ["login.throttled"]  # once per lock


@pytest.mark.parametrize("role", ["admin", "clinician", "operator"])
def test_roles_that_may_change_settings(serve, role) -> None:  # type: ignore[no-untyped-def]
    user = next(name for name, (r, _) in ACCOUNTS.items() if r == role)
    s = serve(user=user)
    assert s.http.put(f"{s.url}/api/settings", json={"threshold": 0.55}).status_code == 200


def test_logout_closes_open_sockets_of_that_session(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    s.auth.session_recheck_s = 0.05
    other = bearer(login_token(s.auth, "op"))  # a second session of the same user

    async def until_closed(ws: ClientConnection) -> int | None:
        try:
            while True:
                await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed as e:
            return e.rcvd.code if e.rcvd else None

    async def main() -> None:
        async with (
            connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel,
            connect(f"{s.ws}/ws/camera", additional_headers=s.headers) as cam,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl,
            connect(f"{s.ws}/ws/telemetry", additional_headers=other) as kept,
        ):
            assert (await _send(ctl, {"type": "heartbeat"})).ok
            await tel.recv()
            assert s.http.post(f"{s.url}/api/logout").status_code == 204
            assert await until_closed(tel) == 4401
            assert await until_closed(cam) == 4401
            await ctl.send(json.dumps({"type": "heartbeat"}))
            assert await until_closed(ctl) == 4401
            # The other session of the same user is untouched.
            assert json.loads(await kept.recv())["type"] in ("hello", "telemetry")

    asyncio.run(main())


def test_one_time_link_redirects_only_to_a_local_path(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "index.html").write_text("<html>grasp-web-client</html>")
    s = serve(web_dist=tmp_path)
    token = s.auth.issue_one_time(s.auth.ensure_demo_user())
    with httpx.Client(base_url=s.url) as c:
        url = httpx.URL(s.url).copy_with(raw_path=f"//evil.example/x?token={token}&a=1".encode())
        r = c.get(url)
        assert r.status_code == 303
        assert r.headers["location"] == "/evil.example/x?a=1"  # a path here, not a host


def test_pages_refuse_foreign_framing_and_api_docs_need_a_login(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "index.html").write_text("<html>grasp-web-client</html>")
    s = serve(web_dist=tmp_path)
    for path in ("/", "/api/health", "/api/login"):
        r = httpx.get(f"{s.url}{path}")
        assert r.headers["x-frame-options"] == "SAMEORIGIN", path
        assert "frame-ancestors 'self'" in r.headers["content-security-policy"], path
        assert r.headers["x-content-type-options"] == "nosniff", path
    for path in ("/docs", "/openapi.json"):
        assert httpx.get(f"{s.url}{path}").status_code == 401, path
        assert s.http.get(f"{s.url}{path}").status_code == 200, path


def _cookie_attributes(set_cookie: str) -> set[str]:
    """The attributes of a Set-Cookie header, without the value and the lifetime."""
    parts = [p.strip().lower() for p in set_cookie.split(";")]
    return {p for p in parts[1:] if not p.startswith(("max-age", "expires"))}


def test_login_link_and_password_login_set_the_same_cookie(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "index.html").write_text("<html>grasp-web-client</html>")
    s = serve(web_dist=tmp_path)
    with httpx.Client(base_url=s.url) as c:
        by_password = c.post("/api/login", json={"username": "op", "password": ACCOUNTS["op"][1]})
        cleared = c.post("/api/logout").headers["set-cookie"]
    token = s.auth.issue_one_time(s.auth.ensure_demo_user())
    with httpx.Client(base_url=s.url) as c:
        by_link = c.get(f"/?token={token}").headers["set-cookie"]
    want = _cookie_attributes(by_password.headers["set-cookie"])
    assert {"httponly", "samesite=strict", "path=/"} <= want
    assert _cookie_attributes(by_link) == want
    assert _cookie_attributes(cleared) == want
    assert by_link.startswith(f"{COOKIE}=") and cleared.startswith(f"{COOKIE}=")


def test_a_lease_whose_holder_left_is_released_audited_and_explained(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import threading
    import time

    from server.app import ServerThread, create_app
    from tests.server.auth.helpers import make_auth
    from tests.server.conftest import make_console

    now = [time.time()]
    auth = make_auth(tmp_path / "db", clock=lambda: now[0])
    console, _ = make_console()
    server = ServerThread(create_app(console, auth=auth), host="127.0.0.1", port=0)
    console.start()
    server.start()
    ws = server.url.replace("http://", "ws://")
    left = threading.Event()
    seen = auth.lease.disconnected

    def disconnected(username: str) -> None:
        seen(username)
        left.set()

    auth.lease.disconnected = disconnected  # type: ignore[method-assign]
    try:
        op = login_token(auth, "op")

        async def open_and_close() -> None:
            async with connect(f"{ws}/ws/control?access_token={op}") as ctl:
                ack = await _send(ctl, {"type": "heartbeat"})
                assert ack.ok  # the connection took the free lease

        asyncio.run(open_and_close())  # the holder closed the tab
        assert left.wait(10)  # and the server saw it go
        clin = bearer(login_token(auth, "clin"))
        assert httpx.get(f"{server.url}/api/lease", headers=clin).json()["holder"] == "op"
        now[0] += 30.0
        got = httpx.get(f"{server.url}/api/lease", headers=clin).json()
        assert got["holder"] is None
        assert got["note"] == "op's control lease was released: no control connection for 30 s"
        entry = auth.audit.entries(limit=1, action="lease.expire")[0]
        assert entry.username == "op" and entry.detail is not None
        assert entry.detail["holder"] is None and "no control connection" in entry.detail["note"]
        taken = httpx.post(f"{server.url}/api/lease/request", headers=clin).json()
        assert taken["holder"] == "clin" and taken["note"] is None
    finally:
        server.stop()
        console.stop()
        auth.close()
