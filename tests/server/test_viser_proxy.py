"""The 3-D view through the console's origin: a real Viser behind the real app, reached
only with a session and from the console's own Origin; share links do nothing."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import viser
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from server.app import ServerThread, create_app
from server.auth.deps import COOKIE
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
    server = ServerThread(create_app(console, auth=auth), host="127.0.0.1", port=0)
    console.start()
    server.start()

    class S:
        pass

    s: Any = S()
    s.console, s.server, s.auth, s.view = console, server, auth, view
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
    r = httpx.get(f"{served.url}/viser/", cookies=jar)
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
