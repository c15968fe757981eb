"""FastAPI dependencies: who is asking, and may they?

REST: ``Authorization: Bearer TOKEN`` or the ``grasp_session`` cookie (HttpOnly,
SameSite=Strict). A cookie-authenticated request that changes something must come from
the console's own origin (``Origin`` matching ``Host`` when the browser sends it), so
another site cannot make a logged-in browser act.

WebSockets: the cookie (same origin checked the same way, against cross-site WebSocket
hijacking), ``?access_token=TOKEN`` or the Bearer header. A refused socket is accepted and
closed at once with 4401 (not logged in) or 4403 (role not allowed), so clients can tell
"log in" from "network trouble".
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable
from typing import Annotated, Literal
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, WebSocket, WebSocketException
from starlette.requests import HTTPConnection

from server.auth.cookies import COOKIE
from server.auth.lease import CONTROL_ROLES
from server.auth.service import Auth, Principal

QUERY_TOKEN = "access_token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: Roles that may change settings and study data.
WRITE_ROLES: frozenset[str] = frozenset({"admin", "clinician", "operator"})

WS_UNAUTHORIZED = 4401
WS_FORBIDDEN = 4403

Via = Literal["bearer", "cookie", "query"]


def get_auth(conn: HTTPConnection) -> Auth:
    auth: Auth = conn.app.state.auth
    return auth


AuthDep = Annotated[Auth, Depends(get_auth)]


def _token(conn: HTTPConnection, *, allow_query: bool) -> tuple[str, Via] | None:
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip(), "bearer"
    if allow_query:
        q = conn.query_params.get(QUERY_TOKEN)
        if q:
            return q, "query"
    cookie = conn.cookies.get(COOKIE)
    if cookie:
        return cookie, "cookie"
    return None


def same_origin(conn: HTTPConnection) -> bool:
    """False when the browser says the request comes from another origin."""
    origin = conn.headers.get("origin")
    if origin is None:
        return True  # not a browser, or a same-origin GET
    host = conn.headers.get("host", "")
    try:
        return urlsplit(origin).netloc.lower() == host.lower() and bool(host)
    except ValueError:
        return False


def client_address(conn: HTTPConnection) -> str | None:
    return f"{conn.client.host}" if conn.client else None


def _resolve(conn: HTTPConnection, *, websocket: bool) -> tuple[Principal | None, str]:
    got = _token(conn, allow_query=websocket)
    if got is None:
        return None, "not logged in: POST /api/login (or open the one-time login link)"
    token, via = got
    conn.state.session_token = token
    unsafe = websocket or conn.scope.get("method") not in SAFE_METHODS
    if via == "cookie" and unsafe and not same_origin(conn):
        return None, "cross-origin request refused"
    p = get_auth(conn).principal(token)
    if p is None:
        return None, "session expired, revoked or invalid: log in again"
    return p, ""


def current_user(conn: HTTPConnection) -> Principal:
    """The logged-in user of a REST request; 401 otherwise."""
    p, why = _resolve(conn, websocket=False)
    if p is None:
        raise HTTPException(status_code=401, detail=why, headers={"WWW-Authenticate": "Bearer"})
    return p


CurrentUser = Annotated[Principal, Depends(current_user)]


def require_role(*roles: str) -> Callable[[Principal], Principal]:
    """A dependency that lets only ``roles`` through (403 for the others)."""
    allowed = frozenset(roles)

    def dep(user: CurrentUser) -> Principal:
        if user.role not in allowed:
            raise HTTPException(
                status_code=403,
                detail=f"{user.role}s may not do this; needs one of: {', '.join(sorted(allowed))}",
            )
        return user

    return dep


Writer = Annotated[Principal, Depends(require_role(*WRITE_ROLES))]
Controller = Annotated[Principal, Depends(require_role(*CONTROL_ROLES))]
Admin = Annotated[Principal, Depends(require_role("admin"))]


async def _refuse(ws: WebSocket, code: int, reason: str) -> None:
    await ws.accept()
    raise WebSocketException(code=code, reason=reason[:120])


async def ws_user(ws: WebSocket) -> Principal:
    """The logged-in user of a WebSocket; closes it with 4401 otherwise."""
    p, why = _resolve(ws, websocket=True)
    if p is None:
        await _refuse(ws, WS_UNAUTHORIZED, why)
        raise AssertionError("unreachable")
    return p


def ws_require_role(*roles: str) -> Callable[[WebSocket], Awaitable[Principal]]:
    allowed = frozenset(roles)

    async def dep(ws: WebSocket) -> Principal:
        p = await ws_user(ws)
        if p.role not in allowed:
            await _refuse(ws, WS_FORBIDDEN, f"{p.role}s may not use this socket")
        return p

    return dep


class SessionCheck:
    """Re-checks a WebSocket's session (logout, expiry, disabled account, changed role)
    at most every ``auth.session_recheck_s``; cheap enough to call per message."""

    def __init__(self, ws: HTTPConnection, user: Principal) -> None:
        self.ws = ws  # a WebSocket, or the request of a long HTTP stream (MJPEG)
        self.user = user
        self.auth = get_auth(ws)
        self._token: str = ws.state.session_token
        self._checked = time.monotonic()

    def valid(self, *, force: bool = False) -> bool:
        now = time.monotonic()
        if not force and now - self._checked < self.auth.session_recheck_s:
            return True
        self._checked = now
        p = self.auth.principal(self._token)
        return p is not None and p.username == self.user.username and p.role == self.user.role

    async def close(self) -> None:
        if not isinstance(self.ws, WebSocket):
            return  # an HTTP stream ends by returning from its body
        with contextlib.suppress(Exception):
            await self.ws.close(code=WS_UNAUTHORIZED, reason="session ended: log in again")

    async def guard(self, coro: Awaitable[None]) -> None:
        """Run ``coro`` (a sender) until it ends or the session does (then close 4401)."""
        task = asyncio.ensure_future(coro)
        try:
            while True:
                done, _ = await asyncio.wait({task}, timeout=self.auth.session_recheck_s)
                if done:
                    task.result()
                    return
                if not self.valid(force=True):
                    task.cancel()
                    await self.close()
                    return
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task


WsUser = Annotated[Principal, Depends(ws_user)]
WsController = Annotated[Principal, Depends(ws_require_role(*CONTROL_ROLES))]
