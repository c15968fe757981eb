"""``/viser/``: the 3-D view, served through the console's origin behind its login.

Viser itself listens on loopback only (a private port nobody else should use) and has
no login and no Origin check. This router proxies its page (``GET /viser/...``) and its
WebSocket (``/viser``) for logged-in users: the session is checked as on the console's
own sockets (re-checked while open), a cookie from another Origin is refused, and the
share-link request of viser's client is disabled in :mod:`server.view3d.viser_view`.

The upstream address comes from the backend's ``viser_upstream`` (``None``: no 3-D
view, 404 / close 4404), and the secret that viser's port asks of every WebSocket from
its ``viser_secret`` (:mod:`server.view3d.private_port`): only this proxy can connect.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import httpx
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import Response
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.auth.deps import CurrentUser, SessionCheck, WsUser, same_origin
from server.view3d.private_port import SECRET_HEADER

log = logging.getLogger(__name__)
router = APIRouter(include_in_schema=False)

#: Response headers passed on from viser's HTTP server.
_PASS_HEADERS = ("content-type", "last-modified", "etag")
WS_NO_VIEW = 4404


def _upstream(conn: Request | WebSocket) -> str | None:
    got: str | None = getattr(conn.app.state.console, "viser_upstream", None)
    return got


def _secret_header(conn: Request | WebSocket) -> dict[str, str]:
    secret: str | None = getattr(conn.app.state.console, "viser_secret", None)
    return {SECRET_HEADER: secret} if secret else {}


@router.get("/viser/{path:path}")
async def viser_page(path: str, request: Request, user: CurrentUser) -> Response:
    """A file of viser's web client (the page the console's iframe shows)."""
    upstream = _upstream(request)
    if upstream is None:
        raise HTTPException(404, "the 3-D view is not running (console started with --no-viser)")
    if not same_origin(request):
        raise HTTPException(403, "the 3-D view is only shown on the console's own pages")
    client: httpx.AsyncClient | None = getattr(request.app.state, "viser_http", None)
    if client is None:
        client = httpx.AsyncClient(timeout=10.0)
        request.app.state.viser_http = client
    url = f"{upstream}/{path}"
    try:
        r = await client.get(url, params=request.query_params, headers=_secret_header(request))
    except httpx.HTTPError as e:
        raise HTTPException(502, f"the 3-D view does not answer: {e}") from None
    headers = {k: r.headers[k] for k in _PASS_HEADERS if k in r.headers}
    headers["cache-control"] = "no-store"
    return Response(content=r.content, status_code=r.status_code, headers=headers)


@router.websocket("/viser")
@router.websocket("/viser/")
async def viser_socket(ws: WebSocket, user: WsUser) -> None:
    """Viser's WebSocket, relayed both ways while the session stays valid."""
    upstream = _upstream(ws)
    if upstream is None:
        await ws.accept()
        await ws.close(code=WS_NO_VIEW, reason="the 3-D view is not running")
        return
    target = "ws" + upstream.removeprefix("http") + "/"
    protocols = list(ws.scope.get("subprotocols") or [])
    try:
        up = await connect(
            target,
            subprotocols=protocols or None,
            additional_headers=_secret_header(ws),
            max_size=None,
            compression=None,
            open_timeout=10,
        )
    except (OSError, ConnectionClosed, TimeoutError) as e:
        log.warning("3-D view WebSocket upstream failed: %s", e)
        await ws.accept()
        await ws.close(code=1011, reason="the 3-D view does not answer")
        return
    await ws.accept(subprotocol=up.subprotocol)
    session = SessionCheck(ws, user)
    relays = [
        asyncio.create_task(session.guard(_down(up, ws))),
        asyncio.create_task(_up(ws, up)),
    ]
    try:
        await asyncio.wait(relays, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in relays:
            t.cancel()
        for t in relays:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await up.close()
        with contextlib.suppress(Exception):
            await ws.close()


async def _down(up: ClientConnection, ws: WebSocket) -> None:
    with contextlib.suppress(ConnectionClosed):
        async for m in up:
            if isinstance(m, bytes):
                await ws.send_bytes(m)
            else:
                await ws.send_text(m)


async def _up(ws: WebSocket, up: ClientConnection) -> None:
    while True:
        m = await ws.receive()
        if m["type"] == "websocket.disconnect":
            return
        if m.get("bytes") is not None:
            await up.send(m["bytes"])
        elif m.get("text") is not None:
            await up.send(m["text"])
