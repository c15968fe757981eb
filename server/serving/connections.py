"""uvicorn's HTTP/1.1 protocol (h11) with the limits slow or greedy clients need.

uvicorn closes an idle kept-alive connection after ``timeout_keep_alive``, but a client
that connects and sends half a request (or nothing) keeps its connection, and a task
waiting for it, for ever. :func:`limited_protocol` makes a protocol class that

* gives a client ``header_timeout_s`` to finish a request's headers, counted from the
  connection (or from the first byte of the next request on a kept-alive connection),
  then closes the connection;
* gives it ``body_timeout_s`` from the end of the headers to finish the body, then
  answers 408 (unless a response has started) and closes;
* leaves an upgraded connection alone (it is a WebSocket's: the timers are disarmed);
* answers 503 and closes when the server already holds ``max_connections`` connections
  (HTTP and WebSocket), or ``max_connections_per_client`` from the same address (trusted
  proxies excepted).

Body sizes are limited per route by FastAPI's ``max_body_size`` (``server.app``).
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from server.serving.limits import ServerLimits

log = logging.getLogger(__name__)

#: Refused connections are logged at most this often.
WARN_EVERY_S = 10.0
_last_warning = [-WARN_EVERY_S]


def _response(status: bytes, text: str) -> bytes:
    """A complete ``connection: close`` response (written straight to the socket)."""
    body = text.encode()
    return (
        b"HTTP/1.1 %s\r\ncontent-type: text/plain; charset=utf-8\r\nretry-after: 5\r\n"
        b"connection: close\r\ncontent-length: %d\r\n\r\n%s" % (status, len(body), body)
    )


def limited_protocol(limits: ServerLimits) -> type[asyncio.Protocol]:
    """An ``H11Protocol`` subclass enforcing ``limits`` (pass it as uvicorn's ``http``)."""

    class LimitedH11Protocol(H11Protocol):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._header_timer: asyncio.TimerHandle | None = None
            self._body_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            why = self._over_cap()
            if why is not None:
                now = time.monotonic()
                if now - _last_warning[0] >= WARN_EVERY_S:  # a flood must not flood the log
                    _last_warning[0] = now
                    log.warning("refused a connection from %s: %s", self._host or "?", why)
                transport.write(_response(b"503 Service Unavailable", f"{why}; try again soon"))
                transport.close()
                return
            self._arm_header_timer()

        @property
        def _host(self) -> str | None:
            return self.client[0] if self.client else None

        def _over_cap(self) -> str | None:
            if len(self.connections) > limits.max_connections:
                return f"the console already serves {limits.max_connections} connections"
            host = self._host
            if host is None or limits.trusted_proxy(host):
                return None
            same = sum(
                1
                for c in self.connections
                if (getattr(c, "client", None) or ("",))[0] == host  # HTTP and WebSocket
            )
            if same > limits.max_connections_per_client:
                return f"{limits.max_connections_per_client} connections from {host} already open"
            return None

        def _arm_header_timer(self) -> None:
            if self._header_timer is None:
                self._header_timer = self.loop.call_later(
                    limits.header_timeout_s, self._headers_too_slow
                )

        def _arm_body_timer(self) -> None:
            if self._body_timer is None:
                self._body_timer = self.loop.call_later(limits.body_timeout_s, self._body_too_slow)

        def _disarm(self, *, header: bool = True, body: bool = True) -> None:
            if header and self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None
            if body and self._body_timer is not None:
                self._body_timer.cancel()
                self._body_timer = None

        def _headers_too_slow(self) -> None:
            self._header_timer = None
            if (
                self.transport.is_closing()
                or self.transport.get_protocol() is not self
                or self.conn.their_state is not h11.IDLE
            ):
                return
            log.info(
                "closed a connection from %s: no complete request headers within %.0f s",
                self._host or "?",
                limits.header_timeout_s,
            )
            self.transport.close()

        def _body_too_slow(self) -> None:
            self._body_timer = None
            if (
                self.transport.is_closing()
                or self.transport.get_protocol() is not self
                or self.conn.their_state is not h11.SEND_BODY
            ):
                return
            log.info(
                "closed a connection from %s: request body not complete within %.0f s",
                self._host or "?",
                limits.body_timeout_s,
            )
            cycle = self.cycle
            if cycle is not None and not cycle.response_started:
                cycle.disconnected = True  # the route's own answer (if any) goes nowhere
                why = f"request body not received within {limits.body_timeout_s:.0f} s"
                self.transport.write(_response(b"408 Request Timeout", why))
            self.transport.close()

        def _track(self) -> None:
            """Arm or disarm the timers for the state the client's side is in now."""
            if self.transport.is_closing() or self.transport.get_protocol() is not self:
                # Closing, or upgraded: the connection is a WebSocket's now, and h11's
                # state (the upgrade request's "body") no longer describes it.
                self._disarm()
                return
            state = self.conn.their_state
            if state is h11.IDLE:  # (the rest of) a request's headers still to come
                self._disarm(header=False)
                self._arm_header_timer()
            elif state is h11.SEND_BODY:
                self._disarm(body=False)
                self._arm_body_timer()
            else:
                self._disarm()

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            # Each clock runs from the first byte (or the end of the headers) and is not
            # reset by more bytes: trickling does not help.
            self._track()

        def on_response_complete(self) -> None:
            self._disarm()  # the keep-alive timeout takes over until new bytes arrive
            super().on_response_complete()
            if self.conn.their_state is not h11.IDLE:  # a pipelined request was parsed
                self._track()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return LimitedH11Protocol
