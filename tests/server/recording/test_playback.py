"""``grasp replay --serve``: a recording played back through the console's web app;
a real WebSocket client sees the recorded run, in order, marked as a replay."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

from websockets.asyncio.client import connect

from server.app import ServerThread, create_app
from server.recording.playback import PlaybackBackend
from server.recording.reader import messages
from server.recording.writer import McapWriter
from tests.server._fakes import make_snapshot
from tests.server.auth.helpers import bearer, login_token, make_auth


def recorded(tmp_path: Path, n: int = 40) -> Path:
    w = McapWriter(tmp_path / "run.mcap", metadata={"class_names": '["cup", "bottle", "box"]'})
    w.start()
    for i in range(n):
        w.tick(make_snapshot(i, 100.0 + i / 30.0))
    w.event("/settings", {"threshold": 0.7, "mode": "shared", "suspend_s": 3.0, "model": "bmlp"})
    w.close()
    return w.path


def test_playback_streams_the_recorded_ticks_marked_as_a_replay(tmp_path: Path) -> None:
    path = recorded(tmp_path)
    backend = PlaybackBackend(path, speed=20.0)
    auth = make_auth(tmp_path / "db")
    headers = bearer(login_token(auth, "obs"))
    server = ServerThread(create_app(backend, auth=auth), port=0)
    wrist = [m.decoded["wrist_actual_deg"] for m in messages(path, topics={"/arm"})]
    try:
        server.start()
        url = server.url.replace("http://", "ws://")

        async def main() -> tuple[dict[str, object], list[dict[str, object]], dict[str, object]]:
            async with (
                connect(f"{url}/ws/telemetry", additional_headers=headers) as tel,
                connect(
                    f"{url}/ws/control", additional_headers=bearer(login_token(auth, "op"))
                ) as ctl,
            ):
                hello = json.loads(await tel.recv())
                backend.start()
                got: list[dict[str, object]] = []
                while not got or got[-1]["tick"] != 39:
                    got.append(json.loads(await tel.recv()))
                await ctl.send(json.dumps({"type": "keydown", "key": "left"}))
                ack = json.loads(await ctl.recv())
                return hello, got, ack

        hello, got, ack = asyncio.run(main())
        assert backend.done.wait(10)
    finally:
        server.stop()
        backend.stop()
        auth.close()
    assert hello["replay"] == "run.mcap at 20×"
    assert hello["class_names"] == ["cup", "bottle", "box"]
    ticks = [int(m["tick"]) for m in got]  # type: ignore[call-overload]
    assert ticks == sorted(ticks) and ticks[-1] == 39  # in order (newest-wins may skip)
    for m in got:
        assert m["probs"] == [0.2, 0.7, 0.1] and m["p_calibrated"] == 0.9
        assert m["wrist"]["actual_deg"] == wrist[int(m["tick"])]  # type: ignore[index, call-overload]
    assert ack["ok"] is False and "replay" in ack["error"]
