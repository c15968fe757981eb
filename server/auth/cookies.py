"""The session cookie: its name and the one set of attributes every place that sets or
clears it uses (HttpOnly, SameSite=Strict, the whole site, Secure over HTTPS)."""

from __future__ import annotations

import time

from starlette.responses import Response

COOKIE = "grasp_session"


def set_session_cookie(response: Response, token: str, expires_at: float, *, https: bool) -> None:
    """Set the session cookie to ``token`` until ``expires_at`` (unix seconds; at least
    one second from now)."""
    response.set_cookie(
        COOKIE,
        token,
        max_age=max(1, int(expires_at - time.time())),
        httponly=True,
        samesite="strict",
        secure=https,
        path="/",
    )


def clear_session_cookie(response: Response, *, https: bool) -> None:
    """Tell the browser to drop the session cookie (same attributes as when it was set)."""
    response.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict", secure=https)
