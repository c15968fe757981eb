"""Flow control on ``/ws/telemetry?window=N``: real WebSocket clients against a real
uvicorn on 127.0.0.1. A client that stops answering is sent at most N messages; when it
answers, it gets the newest tick, not the ones in between."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.wire.protocol import ErrorMessage, HelloMessage, TelemetryMessage


async def _telemetry(ws: ClientConnection) -> TelemetryMessage:
    return TelemetryMessage.model_validate_json(await ws.recv())


async def _until_published(s: Any, seq: int) -> None:
    """Wait (polling the hub, no fixed sleep) until the loop has published ``seq``."""
    while s.console.hub.seq < seq:
        await asyncio.sleep(0.01)


def _sent(s: Any) -> list[int]:
    return [st.sent for st in s.console.hub.client_stats()]


def test_a_client_without_credit_is_sent_at_most_its_window(serve: Any) -> None:
    s = serve(rate_hz=60.0)

    async def main() -> None:
        async with connect(f"{s.ws}/ws/telemetry?window=2", additional_headers=s.headers) as ws:
            hello = HelloMessage.model_validate_json(await ws.recv())
            assert hello.telemetry_window == 2
            first = await _telemetry(ws)
            second = await _telemetry(ws)
            assert second.seq > first.seq
            # 30 more ticks published while this client answers nothing: none sent.
            await _until_published(s, second.seq + 30)
            assert _sent(s) == [2]
            await ws.send(json.dumps({"type": "credit"}))
            newest = await _telemetry(ws)
            # The newest tick, not the next one: everything in between was skipped.
            assert newest.seq >= second.seq + 30
            # Credit keeps the stream going at the loop's pace.
            seqs = [newest.seq]
            for _ in range(10):
                await ws.send(json.dumps({"type": "credit", "n": 1}))
                seqs.append((await _telemetry(ws)).seq)
            assert seqs == sorted(set(seqs))

    asyncio.run(main())


def test_credit_never_accumulates_beyond_the_window(serve: Any) -> None:
    s = serve(rate_hz=60.0)

    async def main() -> None:
        async with connect(f"{s.ws}/ws/telemetry?window=1", additional_headers=s.headers) as ws:
            HelloMessage.model_validate_json(await ws.recv())
            m = await _telemetry(ws)
            # Eight credits for one message: still at most one unanswered message.
            await ws.send(json.dumps({"type": "credit", "n": 8}))
            m = await _telemetry(ws)
            await _until_published(s, m.seq + 20)
            assert _sent(s) == [2]

    asyncio.run(main())


def test_without_window_every_tick_is_pushed_as_before(serve: Any) -> None:
    s = serve(rate_hz=60.0)

    async def main() -> None:
        async with connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as ws:
            hello = HelloMessage.model_validate_json(await ws.recv())
            assert hello.telemetry_window is None
            seqs = [(await _telemetry(ws)).seq for _ in range(10)]
            # Anything the client sends is ignored, as before.
            await ws.send("not json")
            seqs += [(await _telemetry(ws)).seq for _ in range(5)]
        assert len(seqs) == 15 and seqs == sorted(set(seqs))

    asyncio.run(main())


@pytest.mark.parametrize("window", ["0", "9", "two", "-1", "1.5", ""])
def test_a_bad_window_is_refused_with_the_range(serve: Any, window: str) -> None:
    s = serve()

    async def main() -> None:
        url = f"{s.ws}/ws/telemetry?window={window}"
        async with connect(url, additional_headers=s.headers) as ws:
            err = ErrorMessage.model_validate_json(await ws.recv())
            assert "from 1 to 8" in err.error and repr(window) in err.error
            with pytest.raises(ConnectionClosed) as closed:
                await ws.recv()
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008

    asyncio.run(main())


@pytest.mark.parametrize(
    ("message", "says"),
    [
        ('{"type": "credit", "n": 0}', "n"),
        ('{"type": "credit", "n": 9}', "n"),
        ('{"type": "credit", "n": true}', "n"),
        ('{"type": "credit", "extra": 1}', "extra"),
        ('{"type": "heartbeat"}', "type"),
        ("credit", "invalid telemetry credit"),
    ],
)
def test_a_bad_credit_message_closes_with_the_reason(serve: Any, message: str, says: str) -> None:
    s = serve()

    async def main() -> None:
        async with connect(f"{s.ws}/ws/telemetry?window=2", additional_headers=s.headers) as ws:
            HelloMessage.model_validate_json(await ws.recv())
            await ws.send(message)
            err: ErrorMessage | None = None
            with pytest.raises(ConnectionClosed) as closed:
                while True:  # telemetry sent before the server read the message
                    text = await ws.recv()
                    if json.loads(text)["type"] == "error":
                        err = ErrorMessage.model_validate_json(text)
            assert err is not None and "invalid telemetry credit" in err.error
            assert says in err.error
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008

    asyncio.run(main())
