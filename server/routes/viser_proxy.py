"""``/viser/``: the 3-D view, served through the console's origin behind its login.

Viser itself listens on loopback only (a private port nobody else should use) and has
no login and no Origin check. This router proxies its page (``GET /viser/...``) and its
WebSocket (``/viser``) for logged-in users: the session is checked as on the console's
own sockets (re-checked while open), a cookie from another Origin is refused, and the
share-link request of viser's client is disabled in :mod:`server.view3d.viser_view`.

The upstream address comes from the backend's ``viser_upstream`` (``None``: no 3-D
view, 404 / close 4404), and the secret that viser's port asks of every WebSocket from
its ``viser_secret`` (:mod:`server.view3d.private_port`): only this proxy can connect.

The console page shows the view in a sandboxed frame (an opaque origin, its own
renderer process), whose requests carry no SameSite cookie: ``GET /viser/`` (made by
the page, with the cookie) answers with a redirect to ``/viser/t/<ticket>/``, and the
frame's page, files and WebSocket (``/viser/t/<ticket>``) are admitted by that ticket
(:mod:`server.view3d.tickets`). Viser's page is served with
:data:`server.view3d.frame_script.FRAME_SCRIPT` at its top.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import httpx
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.auth.cookies import COOKIE
from server.auth.deps import (
    WS_UNAUTHORIZED,
    CurrentUser,
    SessionCheck,
    WsUser,
    get_auth,
    same_origin,
)
from server.auth.service import Principal
from server.view3d.frame_script import with_frame_script
from server.view3d.private_port import SECRET_HEADER
from server.view3d.tickets import Use, ViewTickets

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


def _tickets(conn: Request | WebSocket) -> ViewTickets:
    got: ViewTickets | None = getattr(conn.app.state, "view_tickets", None)
    if got is None:
        got = ViewTickets()
        conn.app.state.view_tickets = got
    return got


def _frame_origin(conn: Request | WebSocket) -> bool:
    """The console's own origin, or the opaque origin of its sandboxed frame."""
    return conn.headers.get("origin") == "null" or same_origin(conn)


def _admit(conn: Request | WebSocket, ticket: str, use: Use) -> Principal | None:
    """The user a ticket admits for one ``use``: the ticket is valid, its session still
    is, and the request carries no other session's cookie."""
    got = _tickets(conn).admit(ticket, use)
    if got is None:
        return None
    cookie = conn.cookies.get(COOKIE)
    if cookie is not None and cookie != got.session_token:
        return None
    p = get_auth(conn).principal(got.session_token)
    if p is None or p.session_id != got.session_id:
        return None
    conn.state.session_token = got.session_token  # for SessionCheck
    return p


async def _fetch(request: Request, path: str) -> Response:
    upstream = _upstream(request)
    if upstream is None:
        raise HTTPException(404, "the 3-D view is not running (console started with --no-viser)")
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


_TICKET_REFUSED = (
    "this 3-D view link has expired, was used or is not yours: reload the console page"
)


@router.get("/viser/t/{ticket}/{path:path}")
async def viser_ticket_page(ticket: str, path: str, request: Request) -> Response:
    """A file of viser's web client for the sandboxed frame, admitted by its ticket:
    the page (``path`` empty) once, with the frame script at its top; the others (the
    same for everyone) until the ticket expires."""
    if _upstream(request) is None:
        raise HTTPException(404, "the 3-D view is not running (console started with --no-viser)")
    if not _frame_origin(request):
        raise HTTPException(403, "the 3-D view is only shown on the console's own pages")
    use: Use = "page" if path in ("", "index.html") else "file"
    if _admit(request, ticket, use) is None:
        raise HTTPException(401, _TICKET_REFUSED)
    r = await _fetch(request, path)
    if use == "page" and r.status_code == 200:
        r = Response(
            content=with_frame_script(bytes(r.body)),
            status_code=200,
            headers={k: v for k, v in r.headers.items() if k != "content-length"},
        )
    r.headers["referrer-policy"] = "no-referrer"  # the ticket is in this page's URL
    if request.headers.get("origin") == "null":
        r.headers["access-control-allow-origin"] = "null"  # fetched from the frame
    return r


@router.get("/viser/{path:path}")
async def viser_page(path: str, request: Request, user: CurrentUser) -> Response:
    """The page the console's frame shows: a redirect to its ticket URL (the frame's
    own requests carry no cookie); other files of viser's web client as they are."""
    if _upstream(request) is None:
        raise HTTPException(404, "the 3-D view is not running (console started with --no-viser)")
    if not same_origin(request):
        raise HTTPException(403, "the 3-D view is only shown on the console's own pages")
    if path == "":
        ticket = _tickets(request).issue(request.state.session_token, user.session_id)
        query = request.url.query
        target = f"/viser/t/{ticket}/" + (f"?{query}" if query else "")
        return RedirectResponse(target, status_code=303, headers={"cache-control": "no-store"})
    return await _fetch(request, path)


@router.websocket("/viser")
@router.websocket("/viser/")
async def viser_socket(ws: WebSocket, user: WsUser) -> None:
    """Viser's WebSocket for a logged-in client, relayed both ways while the session
    stays valid."""
    await _relay(ws, user)


@router.websocket("/viser/t/{ticket}")
@router.websocket("/viser/t/{ticket}/")
async def viser_ticket_socket(ws: WebSocket, ticket: str) -> None:
    """Viser's WebSocket from the sandboxed frame (``Origin: null``), admitted once by
    its ticket, then relayed like :func:`viser_socket`."""
    user = _admit(ws, ticket, "socket") if _frame_origin(ws) else None
    if user is None:
        await ws.accept()
        await ws.close(code=WS_UNAUTHORIZED, reason=_TICKET_REFUSED[:120])
        return
    await _relay(ws, user)


async def _relay(ws: WebSocket, user: Principal) -> None:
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
