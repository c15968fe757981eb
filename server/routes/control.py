"""``/ws/control``: operator input (keys, heartbeat, demo reaches), one ack per message.

Only users who may control (not observers: closed with 4403) connect; only the holder of
the control lease has messages forwarded. Connecting takes the lease when it is free;
the lease counts each user's open connections (a holder with none for
``lease_absent_release_s`` loses it).
"""

from __future__ import annotations

import itertools
import logging
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from server.auth.deps import AuthDep, SessionCheck, WsController
from server.auth.service import Auth, Principal
from server.backend import ConsoleBackend
from server.routes.deps import ConsoleDep
from server.wire.protocol import (
    MAX_CONTROL_MESSAGE,
    AnyControl,
    ControlAck,
    ReleaseAll,
    parse_control,
)

log = logging.getLogger(__name__)
router = APIRouter(tags=["control"])
_connection_ids = itertools.count(1)


def _first_error(e: ValidationError) -> str:
    err = e.errors()[0]
    where = ".".join(str(p) for p in err["loc"])
    return f"invalid control message: {where + ': ' if where else ''}{err['msg']}"


@router.websocket("/ws/control")
async def control_ws(ws: WebSocket, console: ConsoleDep, user: WsController, auth: AuthDep) -> None:
    await ws.accept()
    # The lease is released when its holder has no control connection for a while.
    auth.lease.connected(user.username)
    try:
        await _serve(ws, console, user, auth)
    finally:
        auth.lease.disconnected(user.username)


async def _serve(ws: WebSocket, console: ConsoleBackend, user: Principal, auth: Auth) -> None:
    # A lease change is audited (a committed write): on the thread pool.
    await run_in_threadpool(auth.lease.acquire_if_free, user.username, user.role)
    session = SessionCheck(ws, user)
    # Held keys and heartbeats are tracked per connection: a silent connection releases
    # its own keys even while another connection of the same user keeps sending.
    source = f"{user.username}/{next(_connection_ids)}"
    try:
        while True:
            frame = await ws.receive()
            # Stamped on receipt: the session check (a database read) and the parsing
            # below must not move the deadman's timeout later than the message came.
            received_at = time.monotonic()
            if frame["type"] == "websocket.disconnect":
                break
            if not session.valid(force=True):  # every message: one indexed read
                await session.close()
                break
            text = frame.get("text")
            if text is None:
                ack = _refusal("control messages are JSON text frames, not binary")
            elif len(text) > MAX_CONTROL_MESSAGE:
                ack = _refusal(
                    f"control message of {len(text)} characters; at most {MAX_CONTROL_MESSAGE}"
                )
            else:
                try:
                    msg = parse_control(text)
                except ValidationError as e:
                    ack = _refusal(_first_error(e))
                else:
                    ack = _forward(msg, console, user.username, auth, source, received_at)
            await ws.send_text(ack.model_dump_json())
    except WebSocketDisconnect:
        pass
    finally:
        # Fail-safe: a control client that leaves must not leave a key held.
        console.control(ReleaseAll(type="release_all"), source=source)


def _refusal(error: str, for_type: str | None = None) -> ControlAck:
    return ControlAck(type="ack", ok=False, for_type=for_type, error=error)


def _forward(
    msg: AnyControl,
    console: ConsoleBackend,
    username: str,
    auth: Auth,
    source: str,
    received_at: float,
) -> ControlAck:
    """Hand ``msg`` (received at ``received_at``, monotonic clock) to the console when
    ``username`` holds the lease; never raises. An emergency stop is taken from anyone
    who may control, lease or not."""
    if msg.type != "estop" and not auth.lease.holds(username):
        holder = auth.lease.state.holder or "nobody"
        return _refusal(
            f"refused: {holder} holds the control lease; POST /api/lease/request to ask for it",
            msg.type,
        )
    try:
        return console.control(msg, source=source, at=received_at)
    except Exception as e:  # a fault must not drop the operator's socket
        log.exception("control message %s failed", msg.type)
        return _refusal(f"{msg.type} failed: {type(e).__name__}: {e}", msg.type)
