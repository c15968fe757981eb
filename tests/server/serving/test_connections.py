"""Slow and greedy clients against a real uvicorn on 127.0.0.1: header and body
timeouts, connection caps."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator

import pytest
from fastapi import FastAPI, WebSocket
from pydantic import BaseModel
from websockets.sync.client import connect as ws_connect

from server.app import ServerThread
from server.serving.limits import ServerLimits


class Echo(BaseModel):
    text: str


def _app() -> FastAPI:
    app = FastAPI()

    @app.get("/ping")
    def ping() -> str:
        return "pong"

    @app.post("/echo")
    def echo(body: Echo) -> Echo:
        return body

    return app


@pytest.fixture
def serve() -> Iterator[Callable[..., ServerThread]]:
    started: list[ServerThread] = []

    def start(**limits: object) -> ServerThread:
        server = ServerThread(
            _app(),
            host="127.0.0.1",
            port=0,
            limits=ServerLimits(**limits),  # type: ignore[arg-type]
        )
        server.start()
        started.append(server)
        return server

    yield start
    for s in started:
        s.stop()


def _connect(server: ServerThread) -> socket.socket:
    return socket.create_connection(("127.0.0.1", server.port), timeout=10)


def _read_all(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes (``socket.timeout`` if it does not)."""
    out = b""
    while True:
        try:
            got = sock.recv(65536)
        except ConnectionResetError:
            return out
        if not got:
            return out
        out += got


def test_half_sent_headers_are_cut_off(serve: Callable[..., ServerThread]) -> None:
    server = serve(header_timeout_s=0.3)
    with _connect(server) as sock:
        sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n")  # never finished
        assert _read_all(sock) == b""  # closed, without an answer


def test_trickled_headers_do_not_reset_the_clock(serve: Callable[..., ServerThread]) -> None:
    server = serve(header_timeout_s=0.5)
    closed = threading.Event()
    sent = [0]
    with _connect(server) as sock:
        sock.sendall(b"GET /ping HTTP/1.1\r\n")

        def trickle() -> None:  # one header byte every 50 ms: 200 bytes take 10 s
            try:
                for b in b"X-Slow: " + b"a" * 192:
                    if closed.wait(0.05):
                        return
                    sock.send(bytes([b]))
                    sent[0] += 1
            except OSError:
                return

        t = threading.Thread(target=trickle, daemon=True)
        t.start()
        assert _read_all(sock) == b""
        closed.set()
        t.join(10)
    assert sent[0] < 150  # closed long before the trickle would have finished


def test_a_slow_body_gets_408(serve: Callable[..., ServerThread]) -> None:
    server = serve(body_timeout_s=0.3)
    with _connect(server) as sock:
        sock.sendall(
            b"POST /echo HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n"
            b'content-length: 100\r\n\r\n{"text": '
        )
        got = _read_all(sock)
    assert got.startswith(b"HTTP/1.1 408 ")
    assert b"request body not received within" in got


def test_a_kept_alive_connection_still_serves(serve: Callable[..., ServerThread]) -> None:
    server = serve(header_timeout_s=0.5)
    with _connect(server) as sock:
        _ping(sock)
        _ping(sock)


def _ping(sock: socket.socket) -> None:
    """One request on ``sock`` (kept alive afterwards): the server has accepted it."""
    sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n\r\n")
    got = b""
    while b"pong" not in got:
        chunk = sock.recv(4096)
        assert chunk, "closed"
        got += chunk
    assert got.startswith(b"HTTP/1.1 200 ")


@pytest.mark.parametrize(
    "limits",
    [
        {"max_connections_per_client": 2},
        {"max_connections": 2},
    ],
)
def test_connections_over_the_cap_get_503(
    serve: Callable[..., ServerThread], limits: dict[str, int]
) -> None:
    server = serve(**limits)
    held = [_connect(server) for _ in range(2)]
    try:
        for s in held:
            _ping(s)
        with _connect(server) as extra:
            got = _read_all(extra)
        assert got.startswith(b"HTTP/1.1 503 ") and b"try again" in got
    finally:
        for s in held:
            s.close()


def _ws_app() -> FastAPI:
    app = _app()

    @app.websocket("/ws")
    async def ws(sock: WebSocket) -> None:
        await sock.accept()
        while True:
            await sock.send_text(await sock.receive_text())

    return app


def test_a_websocket_outlives_the_body_and_header_timeouts() -> None:
    """An upgraded connection is the WebSocket's: the HTTP timers must not close it (they
    did, body_timeout_s after the handshake, for every WebSocket)."""
    server = ServerThread(
        _ws_app(),
        host="127.0.0.1",
        port=0,
        limits=ServerLimits(header_timeout_s=0.2, body_timeout_s=0.2),
    )
    server.start()
    try:
        with ws_connect(server.url.replace("http://", "ws://") + "/ws", open_timeout=10) as ws:
            ws.send("before")
            assert ws.recv(timeout=10) == "before"
            # A quiet socket past both timeouts: the old timers closed it here.
            with pytest.raises(TimeoutError):
                ws.recv(timeout=0.6)
            ws.send("after")
            assert ws.recv(timeout=10) == "after"
    finally:
        server.stop()
