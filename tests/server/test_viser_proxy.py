"""The 3-D view through the console's origin: a real Viser behind the real app, reached
only with a session and from the console's own Origin (or, for the console's sandboxed
frame, with a ticket of that session); share links do nothing."""

from __future__ import annotations

import asyncio
import http.client
import logging
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
import viser
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from server.app import ServerThread, create_app
from server.auth.deps import COOKIE
from server.view3d.frame_script import FRAME_SCRIPT
from server.view3d.tickets import ViewTickets
from server.view3d.viser_view import ViserView
from tests.server.auth.helpers import login_token, make_auth
from tests.server.conftest import make_console

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture
def served(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    from viser import _client_autobuild

    monkeypatch.setattr(_client_autobuild, "ensure_client_is_built", lambda: None)
    console, _ = make_console()
    view = ViserView(console.hub, host="127.0.0.1", port=0, rate_hz=10.0)
    console.add_view(view)
    auth = make_auth(tmp_path / "db")
    app = create_app(console, auth=auth)
    server = ServerThread(app, host="127.0.0.1", port=0)
    console.start()
    server.start()

    class S:
        pass

    s: Any = S()
    s.console, s.server, s.auth, s.view, s.app = console, server, auth, view, app
    s.url = server.url
    s.ws = server.url.replace("http://", "ws://")
    s.token = login_token(auth, "op")
    s.host = server.url.split("//", 1)[1]
    yield s
    server.stop()
    console.stop()
    auth.close()


async def _first_message(url: str, **kw: Any) -> bytes | str:
    async with connect(url, subprotocols=[SUBPROTOCOL], **kw) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == SUBPROTOCOL
        return await asyncio.wait_for(ws.recv(), 10)


async def _close_code(url: str, **kw: Any) -> int | None:
    async with connect(url, subprotocols=[SUBPROTOCOL], **kw) as ws:  # type: ignore[list-item]
        try:
            while True:
                await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed as e:
            return e.rcvd.code if e.rcvd else None


def test_hello_points_at_the_proxied_view_and_viser_listens_on_loopback(served: Any) -> None:
    assert served.console.hello().viser_url == "/viser/"
    assert served.console.hello().viser_port is None
    assert served.console.viser_upstream.startswith("http://127.0.0.1:")


def test_no_session_no_scene(served: Any) -> None:
    assert httpx.get(f"{served.url}/viser/").status_code == 401
    assert asyncio.run(_close_code(f"{served.ws}/viser")) == 4401


def test_logged_in_page_and_socket_are_relayed(served: Any) -> None:
    jar = {COOKIE: served.token}
    r = httpx.get(f"{served.url}/viser/", cookies=jar, follow_redirects=True)
    assert r.status_code == 200 and "<title>Viser</title>" in r.text
    same = {"Origin": f"http://{served.host}", "Cookie": f"{COOKIE}={served.token}"}
    first = asyncio.run(_first_message(f"{served.ws}/viser", additional_headers=same))
    assert isinstance(first, bytes) and first  # viser's scene messages (msgpack)


def test_foreign_origin_is_refused(served: Any) -> None:
    evil = {"Origin": "http://evil.example", "Cookie": f"{COOKIE}={served.token}"}
    assert asyncio.run(_close_code(f"{served.ws}/viser", additional_headers=evil)) == 4401
    r = httpx.get(f"{served.url}/viser/", headers=evil)
    assert r.status_code == 403


def test_share_links_are_disabled(served: Any) -> None:
    assert served.view.server.request_share_url() is None
    assert served.view.server._share_tunnel is None


def test_viser_port_refuses_direct_clients_and_serves_the_proxy(served: Any) -> None:
    direct = served.console.viser_upstream.replace("http://", "ws://") + "/"
    evil = {"Origin": "http://evil.example"}
    assert asyncio.run(_close_code(direct, additional_headers=evil)) == 4403
    same = {"Origin": f"http://{served.host}", "Cookie": f"{COOKIE}={served.token}"}
    assert asyncio.run(_first_message(f"{served.ws}/viser", additional_headers=same))


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _ticket(served: Any, token: str | None = None, query: str = "") -> str:
    """The ticket ``GET /viser/`` redirects the console's frame to."""
    r = httpx.get(f"{served.url}/viser/{query}", cookies={COOKIE: token or served.token})
    assert r.status_code == 303, r.text
    assert r.headers["cache-control"] == "no-store"
    where = r.headers["location"]
    assert where.startswith("/viser/t/") and where.endswith(f"/{query}"), where
    return where.removeprefix("/viser/t/").split("/", 1)[0]


NULL_ORIGIN = {"Origin": "null"}  # what the sandboxed frame sends


def test_the_frame_gets_page_and_socket_with_a_ticket_and_no_cookie(served: Any) -> None:
    ticket = _ticket(served, query="?initialCameraLookAt=0,0,0")
    r = httpx.get(f"{served.url}/viser/t/{ticket}/?initialCameraLookAt=0,0,0")
    assert r.status_code == 200 and "<title>Viser</title>" in r.text
    assert r.text.index(FRAME_SCRIPT) < r.text.index("<script", r.text.index(FRAME_SCRIPT) + 1)
    assert r.headers["referrer-policy"] == "no-referrer"
    url = f"{served.ws}/viser/t/{ticket}"
    first = asyncio.run(_first_message(url, additional_headers=NULL_ORIGIN))
    assert isinstance(first, bytes) and first


def test_a_ticket_opens_one_page_and_one_socket(served: Any) -> None:
    ticket = _ticket(served)
    assert httpx.get(f"{served.url}/viser/t/{ticket}/").status_code == 200
    again = httpx.get(f"{served.url}/viser/t/{ticket}/")
    assert again.status_code == 401 and "reload the console page" in again.text
    url = f"{served.ws}/viser/t/{ticket}"
    assert asyncio.run(_first_message(url, additional_headers=NULL_ORIGIN))
    assert asyncio.run(_close_code(url, additional_headers=NULL_ORIGIN)) == 4401


def test_a_wrong_ticket_opens_nothing(served: Any) -> None:
    ticket = _ticket(served)
    wrong = ticket[:-2] + ("AA" if not ticket.endswith("AA") else "BB")
    assert httpx.get(f"{served.url}/viser/t/{wrong}/").status_code == 401
    url = f"{served.ws}/viser/t/{wrong}"
    assert asyncio.run(_close_code(url, additional_headers=NULL_ORIGIN)) == 4401
    assert httpx.get(f"{served.url}/viser/t/{ticket}/").status_code == 200  # still good


def test_an_expired_ticket_opens_nothing(served: Any) -> None:
    clock = Clock()
    served.app.state.view_tickets = ViewTickets(ttl_s=60.0, clock=clock)
    ticket, socket_ticket = _ticket(served), _ticket(served)
    clock.t += 60.0
    assert httpx.get(f"{served.url}/viser/t/{ticket}/").status_code == 401
    url = f"{served.ws}/viser/t/{socket_ticket}"
    assert asyncio.run(_close_code(url, additional_headers=NULL_ORIGIN)) == 4401


def test_a_ticket_is_worth_nothing_to_another_session_or_after_logout(served: Any) -> None:
    other = login_token(served.auth, "op2")
    ticket = _ticket(served)
    # Sent with another session's cookie (the frame itself sends none).
    mixed = httpx.get(f"{served.url}/viser/t/{ticket}/", cookies={COOKIE: other})
    assert mixed.status_code == 401
    socket_ticket = _ticket(served)
    url = f"{served.ws}/viser/t/{socket_ticket}"
    theirs = {**NULL_ORIGIN, "Cookie": f"{COOKIE}={other}"}
    assert asyncio.run(_close_code(url, additional_headers=theirs)) == 4401
    # The session that asked for it ends: its tickets open nothing.
    page_ticket, socket_ticket = _ticket(served), _ticket(served)
    p = served.auth.principal(served.token)
    assert p is not None
    served.auth.logout(p)
    assert httpx.get(f"{served.url}/viser/t/{page_ticket}/").status_code == 401
    url = f"{served.ws}/viser/t/{socket_ticket}"
    assert asyncio.run(_close_code(url, additional_headers=NULL_ORIGIN)) == 4401


def test_a_ticket_from_another_origin_is_refused(served: Any) -> None:
    ticket = _ticket(served)
    evil = {"Origin": "http://evil.example"}
    assert httpx.get(f"{served.url}/viser/t/{ticket}/", headers=evil).status_code == 403
    url = f"{served.ws}/viser/t/{ticket}"
    assert asyncio.run(_close_code(url, additional_headers=evil)) == 4401


def test_only_a_logged_in_page_gets_a_ticket(served: Any) -> None:
    assert httpx.get(f"{served.url}/viser/").status_code == 401
    evil = {"Origin": "http://evil.example", "Cookie": f"{COOKIE}={served.token}"}
    assert httpx.get(f"{served.url}/viser/", headers=evil).status_code == 403


def _quiet_get(url: str, cookie: str | None = None) -> tuple[int, str]:
    """GET without logging (http.client): (status, Location header)."""
    u = urlsplit(url)
    conn = http.client.HTTPConnection(u.netloc, timeout=10)
    try:
        conn.request("GET", u.path, headers={"Cookie": f"{COOKIE}={cookie}"} if cookie else {})
        r = conn.getresponse()
        r.read()
        return r.status, r.getheader("location") or ""
    finally:
        conn.close()


def test_tickets_are_not_logged(served: Any, caplog: pytest.LogCaptureFixture) -> None:
    """Nothing the server side logs names a ticket: the proxy strips it before its
    upstream requests (which httpx logs), and uvicorn logs no requests. This test's own
    clients log nothing."""
    own = logging.getLogger("tests.viser.client")
    with caplog.at_level(logging.DEBUG):
        status, where = _quiet_get(f"{served.url}/viser/", served.token)
        assert status == 303
        ticket = where.removeprefix("/viser/t/").split("/", 1)[0]
        assert _quiet_get(f"{served.url}/viser/t/{ticket}/")[0] == 200
        url = f"{served.ws}/viser/t/{ticket}"
        assert asyncio.run(_first_message(url, additional_headers=NULL_ORIGIN, logger=own))
        assert _quiet_get(f"{served.url}/viser/t/{ticket}/")[0] == 401
    logged = [r.getMessage() for r in caplog.records if r.name != own.name]
    assert any("HTTP Request: GET http://127.0.0.1:" in m for m in logged)  # upstream
    assert not [m for m in logged if ticket in m]
