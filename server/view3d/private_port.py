"""Viser's port admits only the console's own proxy.

Viser has no login and no Origin check: any program on the machine, and any web page
open in a browser there, could open ``ws://127.0.0.1:<viser port>`` and read the live
target, p̂, θ, wrist angle and gripper state. Each start of the view draws a random
secret (:func:`new_secret`); the console's ``/viser/`` proxy sends it in the
:data:`SECRET_HEADER` request header of its upstream WebSocket, and
:func:`require_secret` closes every other connection with :data:`WS_REFUSED` before
viser sends it anything. A browser cannot set headers on a WebSocket, so a page cannot
send the secret even if it could guess it; the secret never leaves the console's
process.

The check runs in viser's connect hook, before its per-connection senders start: the
handshake completes, then the socket is closed without a message. Viser's HTTP side
serves only its static client files (the same for everyone), which hold no state.
"""

from __future__ import annotations

import hmac
import logging
import secrets
from typing import Any

log = logging.getLogger(__name__)

SECRET_HEADER = "X-Grasp-View-Secret"
#: Close code for a connection without the secret (as the console's own 4403).
WS_REFUSED = 4403


def new_secret() -> str:
    return secrets.token_urlsafe(32)


def require_secret(server: Any, secret: str) -> None:
    """Make the running viser ``server`` (a ``viser.ViserServer``) close every WebSocket
    whose handshake lacks ``SECRET_HEADER: secret``. Connections made before this call
    are closed too (they were not checked)."""
    infra = server._websock_server  # viser.infra.WebsockServer
    expected = secret.encode()

    async def check(client: Any) -> None:
        conn = infra._live_connections.get(client.client_id)
        if conn is None:
            return
        request = getattr(conn, "request", None)
        got = request.headers.get(SECRET_HEADER, "") if request is not None else ""
        if hmac.compare_digest(got.encode(), expected):
            return
        peer = getattr(conn, "remote_address", None)
        log.warning("3-D view: refused a direct connection from %s (not the console)", peer)
        await conn.close(WS_REFUSED, "only the console's /viser/ proxy may connect")

    infra.on_client_connect(check)
    infra.disconnect_all_clients()
