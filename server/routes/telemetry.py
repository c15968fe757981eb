"""``/ws/telemetry``: a hello, then the newest telemetry at the loop rate, coalesced.

``/ws/telemetry?window=N`` (1…8) turns on flow control: the client answers each
telemetry message it has handled with a credit message (``TelemetryCredit``) and is
never sent more than N unanswered, each the newest tick when sent. Without it every
tick is pushed as before. Anything but a valid credit message on a flow-controlled
socket closes it with 1008 and an error message saying why.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.auth.deps import SessionCheck, WsUser
from server.routes.deps import ConsoleDep
from server.runtime.telemetry import Credit
from server.wire.protocol import (
    MAX_TELEMETRY_WINDOW,
    TELEMETRY_WINDOW_PARAM,
    ErrorMessage,
    TelemetryCredit,
)

log = logging.getLogger(__name__)
router = APIRouter(tags=["telemetry"])


#: Close code for a message the socket does not take (RFC 6455 "policy violation").
WS_PROTOCOL_ERROR = 1008


async def run_until_disconnect(
    ws: WebSocket,
    sender: asyncio.Task[None],
    on_text: Callable[[str], str | None] | None = None,
) -> None:
    """Drain incoming messages until the client leaves or ``sender`` ends; then cancel
    whichever is still running. ``on_text`` takes each incoming text message and returns
    None, or an error that closes the socket (binary messages are an error with it)."""

    async def receiver() -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if on_text is None:
                continue
            text = msg.get("text")
            error = (
                on_text(text)
                if text is not None
                else "telemetry credit messages are JSON text, not binary"
            )
            if error is not None:
                with contextlib.suppress(Exception):
                    await ws.send_text(ErrorMessage(type="error", error=error).model_dump_json())
                    await ws.close(code=WS_PROTOCOL_ERROR)
                return

    recv = asyncio.create_task(receiver())
    try:
        done, _ = await asyncio.wait({sender, recv}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (sender, recv):
            task.cancel()
        for task in (sender, recv):
            try:
                await task
            except (asyncio.CancelledError, WebSocketDisconnect):
                pass
            except Exception as e:  # the client vanished mid-send
                log.debug("websocket task ended: %r", e)
    if sender in done and not sender.cancelled() and sender.exception() is None:
        with contextlib.suppress(Exception):
            await ws.close(code=1001)  # the server is going away


def _window(ws: WebSocket) -> tuple[int | None, str | None]:
    """The flow-control window the client asked for (None: none), or an error."""
    raw = ws.query_params.get(TELEMETRY_WINDOW_PARAM)
    if raw is None:
        return None, None
    if not raw.isdigit() or not 1 <= int(raw) <= MAX_TELEMETRY_WINDOW:
        return None, (
            f"?{TELEMETRY_WINDOW_PARAM}= must be a whole number from 1 to "
            f"{MAX_TELEMETRY_WINDOW}, got {raw!r}"
        )
    return int(raw), None


def _credit_reader(credit: Credit) -> Callable[[str], str | None]:
    def on_text(text: str) -> str | None:
        try:
            msg = TelemetryCredit.model_validate_json(text)
        except ValidationError as e:
            err = e.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            return f"invalid telemetry credit: {where + ': ' if where else ''}{err['msg']}"
        credit.grant(msg.n)
        return None

    return on_text


@router.websocket("/ws/telemetry")
async def telemetry_ws(ws: WebSocket, console: ConsoleDep, user: WsUser) -> None:
    await ws.accept()
    window, error = _window(ws)
    if error is not None:
        await ws.send_text(ErrorMessage(type="error", error=error).model_dump_json())
        await ws.close(code=WS_PROTOCOL_ERROR)
        return
    hello = console.hello()
    if window is not None:
        hello = hello.model_copy(update={"telemetry_window": window})
    await ws.send_text(hello.model_dump_json())
    name = f"telemetry {ws.client.host}:{ws.client.port}" if ws.client else "telemetry"
    session = SessionCheck(ws, user)
    credit = Credit(window) if window is not None else None
    sender = asyncio.create_task(
        session.guard(console.hub.stream(ws.send_text, name=name, credit=credit))
    )
    await run_until_disconnect(ws, sender, None if credit is None else _credit_reader(credit))
