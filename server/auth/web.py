"""The one-time login link: ``GET /any/page?token=...`` (not under ``/api`` or ``/ws``)
consumes the token, sets the session cookie and redirects to the same page without the
token, as Jupyter's token URL does. An unknown, used or expired token answers 401."""

from __future__ import annotations

from urllib.parse import parse_qsl, urlencode

from fastapi import FastAPI
from starlette.responses import HTMLResponse, RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.auth.cookies import set_session_cookie
from server.auth.service import Auth, LoginRefused

TOKEN_PARAM = "token"

_INVALID = """<!doctype html><html><head><meta charset="utf-8"><title>Grasp Console</title>
</head><body><h1>This login link is not valid</h1><p>It was used already, has expired or
was mistyped. Restart <code>grasp demo</code> for a new link, or
<a href="/login.html">log in</a> with a username and password.</p></body></html>"""


_THROTTLED = """<!doctype html><html><head><meta charset="utf-8"><title>Grasp Console</title>
</head><body><h1>Too many invalid login links</h1><p>This address opened too many
invalid links. Wait {wait} s, then open a fresh link from <code>grasp demo</code>, or
<a href="/login.html">log in</a> with a username and password.</p></body></html>"""


def local_path(path: str) -> str:
    """``path`` as a path on this server: ``//evil.example/x`` (protocol-relative, another
    host to a browser) becomes ``/evil.example/x``."""
    return "/" + path.lstrip("/\\")


#: Headers on every HTTP response: no framing by other sites (the console frames only
#: its own pages), no MIME sniffing, no plug-ins, no full URLs leaked to other sites.
SECURITY_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"x-frame-options", b"SAMEORIGIN"),
    (b"content-security-policy", b"frame-ancestors 'self'; object-src 'none'; base-uri 'self'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
)


class SecurityHeaders:
    """Pure ASGI middleware adding :data:`SECURITY_HEADERS` to HTTP responses."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                have = {k.lower() for k, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in SECURITY_HEADERS if k not in have]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class OneTimeLogin:
    """Pure ASGI middleware (streams and WebSockets pass through untouched)."""

    def __init__(self, app: ASGIApp, auth: Auth) -> None:
        self.app = app
        self.auth = auth

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope.get("method") not in ("GET", "HEAD")
            or str(scope.get("path", "")).startswith(("/api/", "/ws/"))
        ):
            await self.app(scope, receive, send)
            return
        query = parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
        tokens = [v for k, v in query if k == TOKEN_PARAM]
        if not tokens:
            await self.app(scope, receive, send)
            return
        client = scope.get("client")
        response: Response
        try:
            got = self.auth.redeem_one_time(tokens[0], client=client[0] if client else None)
        except LoginRefused as e:  # this address opened too many invalid links
            wait = max(1, round(e.retry_after_s))
            response = HTMLResponse(_THROTTLED.format(wait=wait), status_code=429)
            response.headers["Retry-After"] = str(wait)
        else:
            if got is None:
                response = HTMLResponse(_INVALID, status_code=401)
            else:
                token, p = got
                rest = urlencode([(k, v) for k, v in query if k != TOKEN_PARAM])
                path = local_path(str(scope.get("path") or "/"))
                response = RedirectResponse(path + (f"?{rest}" if rest else ""), status_code=303)
                https = scope.get("scheme") == "https"
                set_session_cookie(response, token, p.expires_at, https=https)
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers["Cache-Control"] = "no-store"
        await response(scope, receive, send)


def install_one_time_login(app: FastAPI, auth: Auth) -> None:
    app.add_middleware(OneTimeLogin, auth=auth)
    app.add_middleware(SecurityHeaders)  # outermost: also on the one-time redirect
