import asyncio
import json
import math
import threading

import cv2
import numpy as np

from core.jpeg import encode_jpeg
from server.runtime.telemetry import TelemetryHub, snapshot_hub, telemetry_message
from server.wire.protocol import TelemetryMessage
from tests.server._fakes import make_snapshot, make_tick


def test_message_from_tick_fills_every_field() -> None:
    snap = make_snapshot(5)
    m = telemetry_message(snap, seq=9)
    assert m.seq == 9 and m.tick == 5 and m.frame_id == 5
    assert m.probs == [0.2, 0.7, 0.1] and m.target_name == "bottle"
    assert m.latency_ms == {"loop.read": 1.0, "loop.infer": 2.0, "model.total": 4.0}
    assert m.wrist.commanded_deg == 45.0 and m.wrist.actual_deg == 40.0
    assert m.autonomy.state == "holding"
    assert m.devices_healthy
    TelemetryMessage.model_validate_json(m.model_dump_json())


def test_message_without_estimate_and_infinite_suspension() -> None:
    from dataclasses import replace

    from tests.server._fakes import FakeAutonomy

    tick = replace(
        make_tick(1, estimate=False),
        autonomy=FakeAutonomy("suspended", math.inf, "manual wrist command held"),
        faults=("servo bus: unplugged",),
    )
    snap = replace(make_snapshot(1), tick=tick)
    m = telemetry_message(snap, seq=1)
    assert m.probs is None and m.p_calibrated is None
    assert m.autonomy.state == "suspended" and m.autonomy.suspended_until is None
    assert not m.devices_healthy
    json.loads(m.model_dump_json())  # strict JSON: no Infinity


def test_publish_without_event_loop_keeps_newest() -> None:
    hub = snapshot_hub()
    assert hub.latest() is None
    for i in range(3):
        hub.publish(make_snapshot(i))
    got = hub.latest()
    assert got is not None and got[0] == 3 and got[1].tick.index == 2


def test_slow_client_skips_to_newest_and_fast_client_gets_everything() -> None:
    async def main() -> None:
        encoded: list[int] = []

        def encode(item: int, seq: int) -> str:
            encoded.append(seq)
            return str(item)

        hub: TelemetryHub[int] = TelemetryHub(encode)
        hub.attach()
        fast: list[str] = []
        slow: list[str] = []
        fast_got = asyncio.Event()
        release_slow = asyncio.Event()

        async def fast_send(text: str) -> None:
            fast.append(text)
            fast_got.set()

        async def slow_send(text: str) -> None:
            slow.append(text)
            await release_slow.wait()  # a reader that cannot keep up
            release_slow.clear()

        tasks = [
            asyncio.create_task(hub.stream(fast_send, name="fast")),
            asyncio.create_task(hub.stream(slow_send, name="slow")),
        ]
        for i in range(1, 21):
            fast_got.clear()
            # Publish from another thread, as the control loop does.
            th = threading.Thread(target=hub.publish, args=(i,))
            th.start()
            th.join()
            await asyncio.wait_for(fast_got.wait(), 2)
        assert fast == [str(i) for i in range(1, 21)]
        assert slow == ["1"]  # still stuck in its first send
        for _ in range(1000):  # let the slow sender finish its sends, one at a time
            if slow[-1] == "20":
                break
            release_slow.set()
            await asyncio.sleep(0)
        assert slow == ["1", "20"]  # skipped every stale message
        stats = {s.name: s for s in hub.client_stats()}
        assert stats["slow"].skipped == 18 and stats["fast"].skipped == 0
        assert sorted(set(encoded)) == encoded  # each seq encoded once
        hub.detach()
        release_slow.set()
        await asyncio.wait_for(asyncio.gather(*tasks), 2)

    asyncio.run(main())


def test_jpeg_encoded_once_per_frame_for_many_clients() -> None:
    async def main() -> None:
        t = [0.0]
        hub = snapshot_hub(camera_hz=10.0)
        hub._clock = lambda: t[0]  # type: ignore[method-assign]
        hub.attach()
        hub.publish(make_snapshot(1))
        results = await asyncio.gather(*(hub.latest_jpeg() for _ in range(10)))
        assert hub.jpeg_encodes == 1
        assert all(r == results[0] for r in results)
        hub.publish(make_snapshot(2))
        t[0] = 0.05  # inside the 10 Hz cap: the old frame is reused
        got = await hub.latest_jpeg()
        assert got is not None and got[0] == 1 and hub.jpeg_encodes == 1
        t[0] = 0.11
        got = await hub.latest_jpeg()
        assert got is not None and got[0] == 2 and hub.jpeg_encodes == 2

    asyncio.run(main())


def test_encode_jpeg_round_trip() -> None:
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0] = 200  # red
    data = encode_jpeg(rgb)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (16, 16, 3)
    assert back[..., 2].mean() > 150 and back[..., 0].mean() < 50  # BGR: red channel last


def test_a_hub_whose_source_is_down_says_so_once_and_serves_no_stale_frame() -> None:
    """set_down: each telemetry client gets one error with the reason and nothing stale
    after it; the newest frame is not served as live; set_down(None) resumes."""

    async def main() -> None:
        hub = snapshot_hub()
        hub.attach()
        sent: asyncio.Queue[str] = asyncio.Queue()

        async def send(text: str) -> None:
            await sent.put(text)

        task = asyncio.create_task(hub.stream(send, name="c"))
        hub.publish(make_snapshot(0))
        assert json.loads(await asyncio.wait_for(sent.get(), 5))["type"] == "telemetry"
        assert await hub.latest_jpeg() is not None
        hub.set_down("control loop down: its process stopped")
        hub.publish(make_snapshot(1))  # a tick still in flight when it died
        m = json.loads(await asyncio.wait_for(sent.get(), 5))
        assert m == {"type": "error", "error": "control loop down: its process stopped"}
        assert hub.down is not None and await hub.latest_jpeg() is None
        hub.set_down(None)
        hub.publish(make_snapshot(2))
        m = json.loads(await asyncio.wait_for(sent.get(), 5))
        assert m["type"] == "telemetry"
        assert sent.empty()  # one error only, then the new tick
        hub.set_down("again")  # a second outage is told again
        assert json.loads(await asyncio.wait_for(sent.get(), 5))["error"] == "again"
        hub.detach()
        await asyncio.wait_for(task, 5)

    asyncio.run(main())
