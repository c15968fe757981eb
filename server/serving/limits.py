"""The web server's limits on clients, in one value (docs/security.md, "Slow clients and
big bodies")."""

from __future__ import annotations

import ipaddress
from collections.abc import Sequence
from dataclasses import dataclass

#: Seconds a client has to send a request's headers (from connecting, or from the first
#: byte of the next request on a kept-alive connection).
HEADER_TIMEOUT_S = 10.0
#: Seconds a client has to send a request's body, from the end of its headers.
BODY_TIMEOUT_S = 10.0
#: Open connections (HTTP and WebSocket) the server keeps; more are answered 503 and
#: closed at once.
MAX_CONNECTIONS = 512
#: Open connections from one client address (proxies named in ``forwarded_allow_ips``
#: excepted: every client behind them shares their address).
MAX_CONNECTIONS_PER_CLIENT = 128
#: Largest WebSocket message a client may send (the control socket takes 16 KiB).
WS_MAX_MESSAGE = 1024 * 1024
#: Largest request line + headers (h11's own default, named here).
MAX_HEADER_BYTES = 16 * 1024
#: Largest request body of any route (FastAPI's ``max_body_size``; 413 beyond): the
#: console's JSON bodies (settings, study notes of at most 1 000 characters) are far
#: smaller. A ``Content-Length`` over it is refused before the body is read.
MAX_BODY = 64 * 1024
#: Largest body of ``POST /api/login``, the route anyone may call without a session.
MAX_LOGIN_BODY = 4 * 1024


@dataclass(frozen=True)
class ServerLimits:
    header_timeout_s: float = HEADER_TIMEOUT_S
    body_timeout_s: float = BODY_TIMEOUT_S
    max_connections: int = MAX_CONNECTIONS
    max_connections_per_client: int = MAX_CONNECTIONS_PER_CLIENT
    ws_max_message: int = WS_MAX_MESSAGE
    max_header_bytes: int = MAX_HEADER_BYTES
    #: Addresses (IPs or networks) of the reverse proxies whose ``X-Forwarded-For`` /
    #: ``X-Forwarded-Proto`` are believed; empty: nobody's (the client address is the
    #: TCP peer).
    forwarded_allow_ips: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "forwarded_allow_ips", check_proxy_addresses(self.forwarded_allow_ips)
        )

    def trusted_proxy(self, host: str) -> bool:
        """Whether ``host`` (a client address) is one of :attr:`forwarded_allow_ips`."""
        try:
            addr = ipaddress.ip_address(host)
        except ValueError:
            return False
        return any(addr in ipaddress.ip_network(n, strict=False) for n in self.forwarded_allow_ips)


def check_proxy_addresses(values: Sequence[str]) -> tuple[str, ...]:
    """``values`` as a tuple of IP addresses / networks; ``ValueError`` (saying which and
    what is expected) otherwise. ``*`` is refused: it would let any client claim any
    address."""
    out: list[str] = []
    for raw in values:
        v = str(raw).strip()
        if not v:
            continue
        if v == "*":
            raise ValueError(
                "forwarded_allow_ips '*' would trust every client's X-Forwarded-For; "
                "name the reverse proxy's address, e.g. 127.0.0.1"
            )
        try:
            ipaddress.ip_network(v, strict=False)
        except ValueError:
            raise ValueError(
                f"forwarded_allow_ips: {v[:64]!r} is not an IP address or network "
                "(e.g. 127.0.0.1, 10.0.0.0/8)"
            ) from None
        out.append(v)
    return tuple(out)
