"""``/ws/control``: operator input (keys, heartbeat, demo reaches), one ack per message.

Only users who may control (not observers: closed with 4403) connect; only the holder of
the control lease has messages forwarded. Connecting takes the lease when it is free.
"""

from __future__ import annotations

import itertools
import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from server.auth.deps import AuthDep, SessionCheck, WsController
from server.protocol import ControlAck, ReleaseAll, parse_control
from server.routes.deps import ConsoleDep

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
    # A lease change is audited (a committed write): on the thread pool.
    await run_in_threadpool(auth.lease.acquire_if_free, user.username, user.role)
    session = SessionCheck(ws, user)
    # Held keys and heartbeats are tracked per connection: a silent connection releases
    # its own keys even while another connection of the same user keeps sending.
    source = f"{user.username}/{next(_connection_ids)}"
    try:
        while True:
            text = await ws.receive_text()
            if not session.valid(force=True):  # every message: one indexed read
                await session.close()
                break
            try:
                msg = parse_control(text)
            except ValidationError as e:
                ack = ControlAck(type="ack", ok=False, for_type=None, error=_first_error(e))
            else:
                if auth.lease.holds(user.username):
                    ack = console.control(msg, source=source)
                else:
                    holder = auth.lease.state.holder or "nobody"
                    ack = ControlAck(
                        type="ack",
                        ok=False,
                        for_type=msg.type,
                        error=f"refused: {holder} holds the control lease; "
                        "POST /api/lease/request to ask for it",
                    )
            await ws.send_text(ack.model_dump_json())
    except WebSocketDisconnect:
        pass
    finally:
        # Fail-safe: a control client that leaves must not leave a key held.
        console.control(ReleaseAll(type="release_all"), source=source)
