"""Camera frames as JPEG: binary WebSocket messages, MJPEG, or one snapshot."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator

from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import Response, StreamingResponse

from server.auth.deps import CurrentUser, SessionCheck, WsUser
from server.routes.deps import ConsoleDep
from server.routes.telemetry import run_until_disconnect

log = logging.getLogger(__name__)
router = APIRouter(tags=["camera"])

BOUNDARY = "frame"


@router.websocket("/ws/camera")
async def camera_ws(ws: WebSocket, console: ConsoleDep, user: WsUser) -> None:
    """Each binary message is one JPEG image (newest frame, rate-capped)."""
    await ws.accept()

    async def send_frames() -> None:
        async for jpeg in console.hub.camera_frames(name="ws camera"):
            await ws.send_bytes(jpeg)

    session = SessionCheck(ws, user)
    await run_until_disconnect(ws, asyncio.create_task(session.guard(send_frames())))


@router.get("/api/camera.mjpg", response_class=StreamingResponse)
async def camera_mjpeg(
    request: Request, console: ConsoleDep, user: CurrentUser
) -> StreamingResponse:
    """The camera as an MJPEG stream (``<img src="/api/camera.mjpg">``). The session is
    re-checked as on the WebSockets: the stream ends on logout, expiry or a disabled
    account."""
    session = SessionCheck(request, user)

    async def parts() -> AsyncIterator[bytes]:
        async for jpeg in console.hub.camera_frames(name="mjpeg camera"):
            if not session.valid():
                log.info("MJPEG stream of %s ended: session no longer valid", user.username)
                return
            yield (
                (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\n\r\n"
                ).encode()
                + jpeg
                + b"\r\n"
            )

    return StreamingResponse(parts(), media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}")


@router.get("/api/camera.jpg", responses={200: {"content": {"image/jpeg": {}}}})
async def camera_snapshot(console: ConsoleDep, user: CurrentUser) -> Response:
    """The newest camera frame as one JPEG; 503 while there is none or the control loop
    is down (the last frame is not live)."""
    got = await console.hub.latest_jpeg()
    down = console.hub.down
    if down is not None:
        raise HTTPException(status_code=503, detail=f"no live camera frame: {down}")
    if got is None:
        raise HTTPException(status_code=503, detail="no camera frame yet")
    return Response(content=got[1], media_type="image/jpeg")
