"""Tickets that let the console's sandboxed 3-D view frame in without the session cookie.

The console page shows the 3-D view in an ``<iframe sandbox="allow-scripts">``: an opaque
origin, so Chromium runs it in its own renderer process and Viser's software-GL frames
no longer delay the page's key events and telemetry (docs/console.md). A document with
an opaque origin sends no SameSite cookies, so its requests cannot carry the login.

The frame's navigation to ``/viser/`` is made by the console page itself and does carry
the cookie: the proxy answers it with a redirect to ``/viser/t/<ticket>/``, and Viser's
client derives its WebSocket URL from its page's address, so the socket carries the
ticket too. A ticket

* is unguessable (256 random bits) and kept here only as its SHA-256 digest;
* is bound to the session that asked for it: it is worth nothing once that session
  ends (logout, expiry, disabled account), and a request that carries another
  session's cookie with it is refused;
* lives :data:`TICKET_TTL_S` seconds, and opens one page and one WebSocket (the other
  files of Viser's client, the same for everyone, may be fetched with it until it
  expires); the page reloads the frame for a fresh ticket when its socket has closed;
* never appears in a log: the proxy strips it before forwarding, uvicorn's access log
  is off, and the page is served with ``Referrer-Policy: no-referrer``.
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

#: Seconds from issue within which a ticket's page and socket must be opened.
TICKET_TTL_S = 60.0
#: Most tickets held at once (each frame load draws one); the oldest go first.
MAX_TICKETS = 4096

Use = Literal["page", "socket", "file"]


@dataclass
class _Entry:
    session_token: str
    session_id: str
    expires_at: float
    page_used: bool = False
    socket_used: bool = False


@dataclass(frozen=True)
class Admitted:
    """What a valid ticket stands for: the session to check (as a cookie would)."""

    session_token: str
    session_id: str


def _digest(ticket: str) -> bytes:
    return hashlib.sha256(ticket.encode("utf-8", "surrogatepass")).digest()


class ViewTickets:
    """The tickets of one console process (in memory; a restart forgets them all)."""

    def __init__(
        self, *, ttl_s: float = TICKET_TTL_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not ttl_s > 0:
            raise ValueError(f"ttl_s must be positive, got {ttl_s}")
        self.ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._entries: dict[bytes, _Entry] = {}

    def issue(self, session_token: str, session_id: str) -> str:
        """A fresh ticket for the session ``session_id`` (whose token is kept to re-check
        the session on each use)."""
        ticket = secrets.token_urlsafe(32)
        now = self._clock()
        with self._lock:
            self._prune(now)
            while len(self._entries) >= MAX_TICKETS:
                del self._entries[next(iter(self._entries))]
            self._entries[_digest(ticket)] = _Entry(session_token, session_id, now + self.ttl_s)
        return ticket

    def admit(self, ticket: str, use: Use) -> Admitted | None:
        """The session behind ``ticket`` for one ``use``, or ``None``: unknown, expired,
        or its page / socket already opened. The caller still checks the session."""
        now = self._clock()
        with self._lock:
            e = self._entries.get(_digest(ticket))
            if e is None or now >= e.expires_at:
                return None
            if use == "page":
                if e.page_used:
                    return None
                e.page_used = True
            elif use == "socket":
                if e.socket_used:
                    return None
                e.socket_used = True
            return Admitted(e.session_token, e.session_id)

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    def _prune(self, now: float) -> None:
        dead = [k for k, e in self._entries.items() if now >= e.expires_at]
        for k in dead:
            del self._entries[k]
