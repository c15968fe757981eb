"""Real WebSocket clients (``websockets``) against a real uvicorn on 127.0.0.1."""

import asyncio
import itertools
import json
import socket
import time
from typing import Any
from urllib.parse import urlparse

from websockets.asyncio.client import ClientConnection, connect

from server.wire.protocol import ControlAck, HelloMessage, TelemetryMessage


async def _telemetry(conn: ClientConnection) -> TelemetryMessage:
    return TelemetryMessage.model_validate_json(await conn.recv())


async def _until(conn: ClientConnection, pred: Any, limit: int = 600) -> TelemetryMessage:
    for _ in range(limit):
        m = await _telemetry(conn)
        if pred(m):
            return m
    raise AssertionError("condition never reached in telemetry")


async def _send(ctl: ClientConnection, msg: dict[str, Any]) -> ControlAck:
    await ctl.send(json.dumps(msg))
    return ControlAck.model_validate_json(await ctl.recv())


def test_hello_then_schema_valid_telemetry_at_loop_rate(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(rate_hz=60.0)

    async def main() -> None:
        async with connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as ws:
            hello = HelloMessage.model_validate_json(await ws.recv())
            assert hello.class_names == ["bottle", "box", "mug"]
            assert [t.name for t in hello.targets] == ["bottle", "box", "mug"]
            first = await _telemetry(ws)
            t0 = time.monotonic()
            n = 60
            msgs = [await _telemetry(ws) for _ in range(n)]
            rate = n / (time.monotonic() - t0)
        assert rate >= 30.0, f"{rate:.1f} Hz"
        seqs = [first.seq, *(m.seq for m in msgs)]
        assert seqs == sorted(set(seqs))
        last = msgs[-1]
        assert last.probs is not None and len(last.probs) == 3
        assert last.target_name == "box" and last.mode == "shared"
        assert last.autonomy.state == "holding"  # p = 0.3 < θ = 0.5
        assert {"loop.read", "loop.infer", "loop.total", "model.total"} <= set(last.latency_ms)

    asyncio.run(main())


def _small_buffer_socket(url: str) -> socket.socket:
    """A client socket with a small receive buffer: a reader that stops reading
    backs up to the server quickly."""
    u = urlparse(url)
    assert u.hostname is not None and u.port is not None
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
    sock.connect((u.hostname, u.port))
    sock.setblocking(False)
    return sock


def test_slow_reader_is_coalesced_and_fast_reader_keeps_rate(serve) -> None:  # type: ignore[no-untyped-def]
    # Many classes make each message several kB, so the slow reader's socket buffers
    # fill within a fraction of a second.
    names = tuple(f"class{i}" for i in range(400))
    s = serve(rate_hz=120.0, names=names)

    async def main() -> None:
        url = f"{s.ws}/ws/telemetry"
        async with (
            connect(
                url, max_queue=None, additional_headers=s.headers
            ) as fast,  # unbounded: closes promptly at 120 Hz
            connect(
                url,
                additional_headers=s.headers,
                sock=_small_buffer_socket(s.url),
                max_queue=1,
                compression=None,  # repetitive JSON deflates ~10x and would hide the backlog
                close_timeout=0.5,
            ) as slow,
        ):
            await fast.recv()
            await slow.recv()  # hello
            first_slow = await _telemetry(slow)
            # The slow client now stops reading while the fast one takes 240 messages.
            t0 = time.monotonic()
            fast_msgs = [await _telemetry(fast) for _ in range(240)]
            fast_rate = len(fast_msgs) / (time.monotonic() - t0)
            newest = fast_msgs[-1].seq
            # Now drain the slow client: it reaches the newest state without having
            # been sent every message in between.
            got = [first_slow]
            while got[-1].seq < newest:
                got.append(await _telemetry(slow))
            stats = {st.name: st for st in s.console.hub.client_stats()}
            assert len(stats) == 2
            slow_stats = min(stats.values(), key=lambda st: st.sent)
            assert slow_stats.skipped > 0, "the slow client's sender never skipped"
        assert fast_rate >= 30.0, f"fast client {fast_rate:.1f} Hz"
        fast_seqs = [m.seq for m in fast_msgs]
        assert fast_seqs == sorted(set(fast_seqs))
        slow_seqs = [m.seq for m in got]
        assert slow_seqs == sorted(set(slow_seqs))
        assert len(got) < (newest - first_slow.seq) / 2, "the slow client got most messages"
        assert any(b - a > 1 for a, b in itertools.pairwise(slow_seqs))

    asyncio.run(main())


def test_control_messages_reach_the_loop(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(heartbeat_timeout_s=5.0)

    async def main() -> None:
        async with (
            connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl,
        ):
            await tel.recv()
            ack = await _send(ctl, {"type": "keydown", "key": "space"})
            assert ack.ok and ack.for_type == "keydown"
            await _until(tel, lambda m: m.gripper.commanded_closed)
            assert (await _send(ctl, {"type": "keyup", "key": "space"})).ok
            start = (await _telemetry(tel)).wrist.commanded_deg
            assert (await _send(ctl, {"type": "keydown", "key": "left"})).ok
            m = await _until(tel, lambda m: m.wrist.commanded_deg < start - 5)
            assert m.autonomy.state == "suspended"
            assert (await _send(ctl, {"type": "heartbeat"})).ok
            bad = await _send(ctl, {"type": "keydown", "key": "up"})
            assert not bad.ok and bad.error is not None and "key" in bad.error
            assert not (await _send(ctl, {"type": "select_target", "target": 9})).ok
            assert (await _send(ctl, {"type": "select_target", "target": 2})).ok
            m = await _until(tel, lambda m: m.reach.active)
            assert m.reach.target_name == "mug"
            assert s.arm.reaches == [("reach", 2)]
            # Leaving the control socket releases the held arrow (heartbeat timeout is
            # 5 s here, so only the release on disconnect can stop the wrist).
        async with connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel:
            await tel.recv()
            seen: list[float] = []

            def settled(m: TelemetryMessage) -> bool:
                seen.append(m.wrist.commanded_deg)
                return len(seen) >= 3 and seen[-1] == seen[-2] == seen[-3]

            await _until(tel, settled)
            assert seen[-1] > -90.0  # stopped before running into the limit
            assert s.console.unit.held_keys == frozenset()

    asyncio.run(main())


def test_scripted_run_advances_when_each_reach_ends(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()

    async def main() -> None:
        async with (
            connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl,
        ):
            await tel.recv()
            ack = await _send(ctl, {"type": "scripted_run", "targets": [0, 2, 1]})
            assert ack.ok
            for pos, name in enumerate(["bottle", "mug", "box"]):
                m = await _until(tel, lambda m, p=pos: m.reach.active and m.reach.run_position == p)
                assert m.reach.target_name == name and m.reach.run_length == 3
                s.arm.active.clear()  # the simulated reach ends
            await _until(tel, lambda m: not m.reach.active and m.reach.target is None)
        assert [r[1] for r in s.arm.reaches] == [0, 2, 1]
        assert s.console.recognizer.resets >= 3

    asyncio.run(main())


def test_camera_websocket_sends_jpeg(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()

    async def main() -> None:
        async with connect(f"{s.ws}/ws/camera", additional_headers=s.headers) as cam:
            a = await cam.recv()
            b = await cam.recv()
        assert isinstance(a, bytes) and a[:2] == b"\xff\xd8" and a != b

    asyncio.run(main())


def test_frozen_tab_releases_its_arrow_although_another_tab_sends_heartbeats(serve) -> None:  # type: ignore[no-untyped-def]
    """Two control connections of one user: the one that holds → goes silent, the
    other keeps sending heartbeats; the arrow must still stop at the timeout."""
    s = serve(heartbeat_timeout_s=0.25, manual_rate_deg_s=60.0)

    async def main() -> None:
        async with (
            connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as frozen,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as other,
        ):
            await tel.recv()
            assert (await _send(frozen, {"type": "keydown", "key": "right"})).ok
            t0 = time.monotonic()
            await _until(tel, lambda m: m.autonomy.state == "suspended")
            # `frozen` now sends nothing; `other` sends heartbeats for 1.2 s.
            while time.monotonic() - t0 < 1.2:
                assert (await _send(other, {"type": "heartbeat"})).ok
                await asyncio.sleep(0.05)
            assert s.console.unit.held_keys == frozenset()
            m = await _telemetry(tel)
            # 0.25 s at 60 °/s plus scheduling slack, not 1.2 s of rotation (72°).
            assert m.wrist.commanded_deg < 30.0

    asyncio.run(main())


def test_the_next_ack_says_which_keys_the_server_released(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(heartbeat_timeout_s=0.25, manual_rate_deg_s=60.0)

    async def main() -> None:
        async with (
            connect(f"{s.ws}/ws/telemetry", additional_headers=s.headers) as tel,
            connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl,
        ):
            await tel.recv()
            ack = await _send(ctl, {"type": "keydown", "key": "right"})
            assert ack.ok and ack.released == []
            seen: list[float] = []

            def stopped(m: TelemetryMessage) -> bool:  # turned, then 5 ticks unchanged
                seen.append(m.wrist.commanded_deg)
                return len(seen) > 6 and seen[-1] > seen[0] and len(set(seen[-5:])) == 1

            await _until(tel, stopped)  # silent: the deadman released →
            ack = await _send(ctl, {"type": "heartbeat"})
            assert ack.ok and ack.released == ["right"]
            assert (await _send(ctl, {"type": "heartbeat"})).released == []  # said once

    asyncio.run(main())


def test_a_control_message_is_stamped_when_received_not_after_the_session_check(
    serve, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    """The deadman counts from the stamp: a slow per-message session check (a database
    read) must not move it later. The stamp handed to the console precedes the check."""
    from server.auth.deps import SessionCheck

    s = serve(heartbeat_timeout_s=5.0)
    checks: list[float] = []  # when each per-message check began
    stamps: list[tuple[str, float | None]] = []
    check = SessionCheck.valid

    def slow_check(self: SessionCheck, *, force: bool = False) -> bool:
        checks.append(time.monotonic())
        time.sleep(0.02)  # a slow database read
        return check(self, force=force)

    forward = s.console.control

    def recording(msg: Any, **kw: Any) -> ControlAck:
        stamps.append((msg.type, kw.get("at")))
        return forward(msg, **kw)

    monkeypatch.setattr(SessionCheck, "valid", slow_check)
    s.console.control = recording  # type: ignore[method-assign]

    async def main() -> None:
        async with connect(f"{s.ws}/ws/control", additional_headers=s.headers) as ctl:
            assert (await _send(ctl, {"type": "keydown", "key": "left"})).ok
            assert (await _send(ctl, {"type": "heartbeat"})).ok
            assert (await _send(ctl, {"type": "keyup", "key": "left"})).ok

    asyncio.run(main())
    forwarded = [(kind, at) for kind, at in stamps if kind != "release_all"]
    assert [kind for kind, _ in forwarded] == ["keydown", "heartbeat", "keyup"]
    assert len(checks) == 3
    for (kind, at), began in zip(forwarded, checks, strict=True):
        assert at is not None, kind
        assert at <= began, kind
