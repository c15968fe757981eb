"""Fault injection: stale frames, a silent client, a crashing recognizer, an unplugged
camera, and a Maestro whose pseudo-terminal is closed mid-run and plugged back."""

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest

from hardware.config import ChannelConfig, MaestroConfig
from hardware.maestro import MaestroBus
from server.control.loop import ControlLoop, Tick
from server.control.wrist import AutonomyState, InputEvent, WristConfig, WristControlUnit
from tests.hardware.pty_maestro import PEER_ANSWER_S, PtyMaestro
from tests.server.loop_fakes import FakeBus, FakeCamera, FakeClock, ScriptedRecognizer

ANGLES = {0: -45.0, 1: 30.0, 2: 60.0, 3: 0.0}
DT = 1 / 30


def unit(**kw: object) -> WristControlUnit:
    return WristControlUnit(WristConfig(grasp_angles=dict(ANGLES), **kw))  # type: ignore[arg-type]


def cycles(loop: ControlLoop, clock: FakeClock, n: int, dt: float = DT) -> list[Tick]:
    out = []
    for _ in range(n):
        out.append(loop.run_once())
        clock.advance(dt)
    return out


def test_stale_frames_block_autonomy_until_fresh_again() -> None:
    clock = FakeClock()
    cam, bus = FakeCamera(clock), FakeBus(clock)
    rec = ScriptedRecognizer(1, 0.9)
    loop = ControlLoop(cam, bus, rec, unit(), clock=clock, stale_frame_s=0.2)
    cycles(loop, clock, 2)
    cam.frozen = True  # driver keeps handing out the same old frame
    ticks = cycles(loop, clock, 10)
    rec.target = 0  # recognizer would now say something else
    ticks += cycles(loop, clock, 10)
    stale = [t for t in ticks if t.frame_age_s > 0.2]
    assert stale and all(t.autonomy.state is AutonomyState.BLOCKED for t in stale)
    assert all(t.command.wrist_deg == 30.0 for t in ticks)
    assert any("old" in f for f in stale[-1].faults)
    cam.frozen = False
    ticks = cycles(loop, clock, 2)
    assert ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert ticks[-1].command.wrist_deg == -45.0


def test_silent_client_stops_held_arrow_within_250ms() -> None:
    clock = FakeClock()
    cam, bus = FakeCamera(clock), FakeBus(clock)
    loop = ControlLoop(cam, bus, None, unit(manual_rate_deg_s=90.0), clock=clock)
    cycles(loop, clock, 2)
    t_down = clock()
    loop.submit(InputEvent("keydown", "right"))
    ticks = cycles(loop, clock, 45)  # 1.5 s, and the client never says anything again
    moving = [
        t for prev, t in itertools.pairwise(ticks)
        if t.command.wrist_deg != prev.command.wrist_deg
    ]  # fmt: skip
    assert moving, "the arrow did move while the client was alive"
    assert max(t.t for t in moving) - t_down <= 0.25 + DT
    assert ticks[-1].command.wrist_deg == pytest.approx(90.0 * 0.25)


def test_heartbeats_keep_a_held_arrow_going() -> None:
    clock = FakeClock()
    loop = ControlLoop(FakeCamera(clock), FakeBus(clock), None, unit(), clock=clock)
    loop.submit(InputEvent("keydown", "right"))
    for _ in range(30):
        loop.submit(InputEvent("heartbeat"))
        loop.run_once()
        clock.advance(DT)
    assert loop.run_once().command.wrist_deg == pytest.approx(60.0, abs=0.01)


def test_recognizer_exception_is_reported_and_blocks_autonomy() -> None:
    clock = FakeClock()
    rec = ScriptedRecognizer(2, 0.95)
    rec.explode = True
    loop = ControlLoop(FakeCamera(clock), FakeBus(clock), rec, unit(), clock=clock)
    ticks = cycles(loop, clock, 5)
    assert all(any("recognizer" in f for f in t.faults) for t in ticks)
    assert all(t.command.wrist_deg == 0.0 for t in ticks)
    assert ticks[-1].autonomy.state is AutonomyState.BLOCKED
    rec.explode = False
    assert cycles(loop, clock, 1)[0].command.wrist_deg == 60.0
    assert loop.stats()["recognizer_errors"] == 5


def test_camera_unplug_reconnects_with_backoff() -> None:
    clock = FakeClock()
    cam = FakeCamera(clock)
    loop = ControlLoop(
        cam, FakeBus(clock), ScriptedRecognizer(1, 0.9), unit(), clock=clock,
        reconnect_backoff_s=(0.1, 0.4),
    )  # fmt: skip
    cycles(loop, clock, 3)
    cam.fail = True
    ticks = cycles(loop, clock, 60)  # 2 s unplugged
    assert all(t.frame is None and t.faults for t in ticks)
    assert all(t.autonomy.state is AutonomyState.BLOCKED for t in ticks)
    tries = [t.t for t in ticks if "retrying" not in t.faults[0]]
    gaps = [b - a for a, b in itertools.pairwise(tries)]
    expected = [0.1, 0.2, 0.4, 0.4, 0.4]  # doubling from 0.1 s, capped at 0.4 s
    assert len(gaps) == len(expected)
    for gap, want in zip(gaps, expected, strict=True):
        assert want - 1e-9 <= gap <= want + DT + 1e-9  # retried on the first cycle due
    assert loop.stats()["camera"]["failures"] == len(tries)
    cam.fail = False
    ticks = cycles(loop, clock, 15)
    assert ticks[-1].frame is not None and ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert loop.stats()["camera"]["reconnects"] == 1


@pytest.fixture
def peer(tmp_path: Path) -> Iterator[PtyMaestro]:
    p = PtyMaestro(tmp_path / "ttyMaestro")
    yield p
    p.unplug()


def test_maestro_unplugged_mid_run_then_plugged_back(peer: PtyMaestro) -> None:
    clock = FakeClock()
    cfg = MaestroConfig(port=peer.port, timeout_s=PEER_ANSWER_S, wrist=ChannelConfig(channel=0))
    bus = MaestroBus(cfg, clock=clock)
    rec = ScriptedRecognizer(2, 0.9)
    loop = ControlLoop(
        FakeCamera(clock), bus, rec, unit(), clock=clock, reconnect_backoff_s=(0.1, 0.5)
    )
    ticks = cycles(loop, clock, 3)
    assert ticks[-1].arm.healthy and ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert peer.targets[0] == round((1500 + 60 * 500 / 90) * 4)

    peer.unplug()
    rec.target = 1  # the recognizer changes its mind while the controller is gone
    ticks = cycles(loop, clock, 30)
    assert all(not t.arm.healthy for t in ticks[1:])
    assert all(any("servo bus" in f for f in t.faults) for t in ticks)
    assert all(t.autonomy.state is AutonomyState.BLOCKED for t in ticks[1:])
    assert not loop.stats()["bus"]["connected"]

    peer.plug()
    ticks = cycles(loop, clock, 30)
    assert ticks[-1].arm.healthy and ticks[-1].faults == ()
    assert ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert peer.targets[0] == round((1500 + 30 * 500 / 90) * 4)
    assert loop.stats()["bus"]["reconnects"] == 1
    loop.close_devices()


def test_maestro_error_flags_are_surfaced_and_block_autonomy(peer: PtyMaestro) -> None:
    clock = FakeClock()
    bus = MaestroBus(MaestroConfig(port=peer.port, timeout_s=PEER_ANSWER_S), clock=clock)
    rec = ScriptedRecognizer(2, 0.9)
    loop = ControlLoop(FakeCamera(clock), bus, rec, unit(), clock=clock)
    cycles(loop, clock, 2)
    peer.error_bits = (1 << 0) | (1 << 2)
    rec.target = 0
    t_err = cycles(loop, clock, 1)[0]
    assert "serial_signal_error" in t_err.arm.errors
    assert any("serial_rx_buffer_full" in f for f in t_err.faults)
    t_next = cycles(loop, clock, 1)[0]
    assert t_next.autonomy.state is AutonomyState.BLOCKED  # decided on the unhealthy state
    assert t_next.arm.healthy  # reading the errors cleared them
    assert cycles(loop, clock, 1)[0].command.wrist_deg == -45.0
    loop.close_devices()
