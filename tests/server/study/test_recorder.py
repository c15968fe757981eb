"""The recorder attached to a real Console (fake devices) records ticks and input
into the running session, throttled, and nothing while no session runs."""

from __future__ import annotations

from server.study.recorder import ConsoleRecorder
from server.study.schemas import ParticipantCreate
from server.study.service import StudyService
from server.wire.protocol import Heartbeat, KeyDown, KeyUp
from tests.server.conftest import make_console
from tests.server.study.conftest import FakeClock


def test_console_ticks_and_keys_become_session_events(
    service: StudyService, clock: FakeClock
) -> None:
    console, _arm = make_console()
    console.loop.clock = clock  # the loop's tick times and the session time agree
    rec = ConsoleRecorder(service, estimate_hz=5.0)
    rec.attach(console)
    try:
        console.loop.run_once()  # no session yet: nothing recorded
        p = service.create_participant(ParticipantCreate(code="P01"))
        s = service.start_next(p.id)
        for _ in range(20):  # 1 s of ticks at 20 Hz
            clock.advance(0.05)
            console.loop.run_once()
        console.control(KeyDown(type="keydown", key="left"))
        console.control(Heartbeat(type="heartbeat"))
        console.control(KeyUp(type="keyup", key="left"))
        service.stop(s.id)
        console.loop.run_once()  # after stop: not recorded
        service.flush()
        kinds = [e.kind for e in service.session(s.id).events]
    finally:
        rec.detach()
        console.loop.close_devices()
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert kinds.count("settings") == 1
    # throttled to 5 Hz: 1 s of 20 Hz ticks gives 5 traces (±1 at the edges)
    assert 4 <= kinds.count("estimate") <= 6
    assert kinds.count("wrist") == kinds.count("estimate")
    assert kinds.count("manual") == 2  # heartbeats are not recorded
    assert console.tick_listeners == [] and console.control_listeners == []
