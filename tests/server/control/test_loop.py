import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from hardware.base import ArmState, ServoCommand
from hardware.config import SimArmConfig
from hardware.maestro import MaestroBus
from hardware.opencv_camera import OpenCVCamera
from hardware.sim_arm import SimArm, slot_class
from hardware.sim_arm import grasp_angles as sim_grasp_angles
from server.control.cycle_timer import CycleTimer
from server.control.devices import DevicesConfig, build_devices
from server.control.loop import EXPIRY_MARGIN_S, SECTIONS, ControlLoop, Tick
from server.control.wrist import AutonomyState, InputEvent, WristConfig, WristControlUnit
from server.settings import load_config
from tests.hardware.pty_maestro import PEER_ANSWER_S, PtyMaestro
from tests.server.loop_fakes import FakeBus, FakeCamera, FakeClock, ScriptedRecognizer

ANGLES = {0: -45.0, 1: 30.0, 2: 60.0, 3: 0.0}


def make_loop(
    p: float = 0.9, target: int = 2, mode: str = "shared", **kw: object
) -> tuple[ControlLoop, FakeClock, FakeCamera, FakeBus, ScriptedRecognizer]:
    clock = FakeClock()
    cam = FakeCamera(clock, read_cost_s=float(kw.pop("read_cost_s", 0.0)))  # type: ignore[arg-type]
    bus = FakeBus(clock)
    rec = ScriptedRecognizer(target, p)
    unit = WristControlUnit(WristConfig(grasp_angles=dict(ANGLES), mode=mode))  # type: ignore[arg-type]
    loop = ControlLoop(cam, bus, rec, unit, clock=clock, **kw)  # type: ignore[arg-type]
    return loop, clock, cam, bus, rec


def cycles(loop: ControlLoop, clock: FakeClock, n: int, dt: float = 1 / 30) -> list[Tick]:
    out = []
    for _ in range(n):
        out.append(loop.run_once())
        clock.advance(dt)
    return out


def test_confident_recognizer_drives_wrist_to_grasp_angle() -> None:
    loop, clock, _, bus, rec = make_loop()
    ticks = cycles(loop, clock, 3)
    # first cycle: the bus only just connected, so no autonomy yet
    assert ticks[0].autonomy.state is AutonomyState.BLOCKED
    assert ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert bus.sent[-1].wrist_deg == 60.0
    assert ticks[-1].arm.wrist_cmd_deg == 60.0
    assert rec.steps == 3
    assert all(t.faults == () for t in ticks)
    assert [t.index for t in ticks] == [0, 1, 2]
    assert set(SECTIONS) <= set(ticks[-1].timings_ms)


def test_manual_mode_never_moves_by_itself() -> None:
    loop, clock, _, bus, _ = make_loop(p=0.999, mode="manual")
    cycles(loop, clock, 30)
    assert {c.wrist_deg for c in bus.sent} == {0.0}


def test_low_confidence_holds() -> None:
    loop, clock, _, bus, _ = make_loop(p=0.3)
    ticks = cycles(loop, clock, 10)
    assert {c.wrist_deg for c in bus.sent} == {0.0}
    assert ticks[-1].autonomy.state is AutonomyState.HOLDING


def test_manual_input_is_applied_and_suspends_autonomy() -> None:
    loop, clock, _, bus, _ = make_loop()
    cycles(loop, clock, 3)
    loop.submit(InputEvent("keydown", "space"))
    loop.submit(InputEvent("keydown", "left"))
    ticks = cycles(loop, clock, 6)  # 0.2 s of left arrow with heartbeats from keydown
    loop.submit(InputEvent("keyup", "left"))
    ticks += cycles(loop, clock, 2)
    assert bus.sent[-1].gripper_closed
    assert bus.sent[-1].wrist_deg < 60.0
    assert ticks[-1].autonomy.state is AutonomyState.SUSPENDED
    clock.advance(3.0)
    assert loop.run_once().command.wrist_deg == 60.0


def test_overruns_are_counted_and_sections_timed() -> None:
    loop, clock, _, _, _ = make_loop(read_cost_s=0.05)
    ticks = cycles(loop, clock, 4)
    assert ticks[-1].overruns == 4
    assert ticks[-1].timings_ms["read"] == pytest.approx(50.0)
    assert loop.stats()["overruns"] == 4
    assert loop.stats()["sections_ms"]["read"]["max"] == pytest.approx(50.0)


def test_same_frame_is_not_stepped_twice() -> None:
    loop, clock, cam, _, rec = make_loop()
    cycles(loop, clock, 2)
    cam.frozen = True
    cycles(loop, clock, 3, dt=0.01)  # repeated but still fresh frame
    assert rec.steps == 2


def test_reset_request_reaches_recognizer_in_the_loop() -> None:
    loop, clock, _, _, rec = make_loop()
    loop.request_reset()
    cycles(loop, clock, 2)
    assert rec.resets == 1


def test_consumer_exception_does_not_break_the_loop() -> None:
    def bad(_: Tick) -> None:
        raise RuntimeError("slow browser")

    loop, clock, _, _, _ = make_loop(on_tick=bad)
    ticks = cycles(loop, clock, 3)
    assert ticks[-1].autonomy.state is AutonomyState.ACTIVE


class RealClock(FakeClock):
    def __call__(self) -> float:
        return time.monotonic()


def test_thread_runs_and_stops_and_closes_devices() -> None:
    clock_cam = RealClock()
    cam = FakeCamera(clock_cam)
    bus = FakeBus(clock_cam)
    enough = threading.Event()
    seen: list[Tick] = []

    def on_tick(t: Tick) -> None:
        seen.append(t)
        if len(seen) >= 5:
            enough.set()

    unit = WristControlUnit(WristConfig(grasp_angles=dict(ANGLES)))
    loop = ControlLoop(
        cam, bus, ScriptedRecognizer(1, 0.9), unit, rate_hz=200.0, on_tick=on_tick,
        clock=clock_cam,
    )  # fmt: skip
    loop.start()
    assert enough.wait(10)
    loop.submit(InputEvent("keydown", "space"))
    loop.stop()
    assert not loop.running
    assert not cam.open and not bus.open
    assert loop.stats()["cycles"] >= 5


def test_cycle_timer_sections_and_stats() -> None:
    clock = FakeClock(0.0)
    timer = CycleTimer(0.1, clock=clock)
    timer.begin()
    with timer.section("a"):
        clock.advance(0.02)
    with timer.section("b"):
        clock.advance(0.09)
    timings, overran = timer.end()
    assert timings == pytest.approx({"a": 20.0, "b": 90.0, "total": 110.0})
    assert overran and timer.overruns == 1
    assert timer.stats()["total"]["mean"] == pytest.approx(110.0)
    with pytest.raises(RuntimeError):
        timer.end()


def test_cycle_timer_stats_while_the_loop_thread_ends_cycles() -> None:
    """/api/health reads the statistics on a web thread while the loop thread ends cycles
    into the full history (each append drops the oldest). Reading must never see the
    history change under it: that was a 500 from /api/health ("deque mutated during
    iteration"). A tiny switch interval makes the threads interleave often."""
    import sys

    old = sys.getswitchinterval()
    timer = CycleTimer(1.0, window=300)
    for _ in range(300):
        timer.begin()
        timer.end()
    stop = threading.Event()

    def cycles() -> None:
        while not stop.is_set():
            timer.begin()
            with timer.section("read"):
                pass
            timer.end()

    t = threading.Thread(target=cycles, daemon=True)
    sys.setswitchinterval(1e-6)
    try:
        t.start()
        for _ in range(300):
            assert timer.stats()["total"]["max"] >= 0.0
    finally:
        stop.set()
        t.join(timeout=10)
        sys.setswitchinterval(old)
    assert not t.is_alive()


# -- devices from config ----------------------------------------------------------------------
def test_devices_from_config_real_and_sim(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRASP_DEVICES__MAESTRO__PORT", str(tmp_path / "ttyFromEnv"))
    cfg_file = tmp_path / "console.json"
    cfg_file.write_text(
        json.dumps({"devices": {"kind": "real", "camera": {"source": "clip.avi", "fps": 25}}})
    )
    cfg = load_config(cfg_file).devices
    devs = build_devices(cfg)
    assert isinstance(devs.bus, MaestroBus) and isinstance(devs.camera, OpenCVCamera)
    assert devs.bus.config.port.endswith("ttyFromEnv") and devs.rate_hz == 25.0
    assert devs.kind == "real" and devs.sim_arm is None
    sim = build_devices(DevicesConfig(kind="sim", grasp_angles={0: 10.0}))
    assert sim.sim_arm is not None and sim.camera is sim.sim_arm.camera
    assert sim.grasp_angles == {0: 10.0}


def test_bad_device_config_is_a_user_error(tmp_path: Path) -> None:
    def load(devices: object) -> None:
        (tmp_path / "c.json").write_text(json.dumps({"devices": devices}))
        load_config(tmp_path / "c.json")

    with pytest.raises(UserError, match="kind"):
        load({"kind": "robot"})
    with pytest.raises(UserError, match="gripper"):
        load({"maestro": {"wrist": {"channel": 1}, "gripper": {"channel": 1}}})
    with pytest.raises(UserError, match="class 2: grasp angle must be between -90"):
        load({"grasp_angles": {"2": 120}})
    with pytest.raises(UserError, match="not found"):
        load_config(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(UserError, match="JSON"):
        load_config(tmp_path / "bad.json")
    (tmp_path / "old.toml").write_text('[maestro]\nport = "/dev/ttyACM1"\n')
    with pytest.raises(UserError, match=r"maestro now go\(es\) under \[devices\]"):
        load_config(tmp_path / "old.toml")


def test_device_flag_keeps_device_settings_from_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("GRASP_DEVICES__MAESTRO__PORT", "/dev/ttyACM7")
    cfg = load_config(None, {"devices": "real"})
    assert cfg.devices.kind == "real" and cfg.devices.maestro.port == "/dev/ttyACM7"


def test_real_devices_drive_a_pty_maestro(tmp_path: Path) -> None:
    peer = PtyMaestro(tmp_path / "ttyMaestro")
    try:
        clock = FakeClock()
        devs = build_devices(
            DevicesConfig(kind="real", maestro={"port": peer.port, "timeout_s": PEER_ANSWER_S}),
            clock=clock,
        )
        cam = FakeCamera(clock)  # no camera device here; the bus is the real driver
        unit = WristControlUnit(WristConfig(grasp_angles=devs.grasp_angles))
        loop = ControlLoop(cam, devs.bus, ScriptedRecognizer(1, 0.9), unit, clock=clock)
        cycles(loop, clock, 3)
        assert peer.targets[0] == round((1500 + devs.grasp_angles[1] * 500 / 90) * 4)
        loop.close_devices()
    finally:
        peer.unplug()


# -- end to end with the simulated arm --------------------------------------------------------
def sim_reach_run(mode: str) -> tuple[list[Tick], float, SimArm]:
    from sim.trajectories import human_trial

    cfg = SimArmConfig(width=64, height=64, permutation=(3, 1, 0, 2))
    clock = FakeClock(0.0)
    arm = SimArm(cfg, clock=clock)
    traj = human_trial(0, np.random.default_rng(3), seat=2)
    target_class = slot_class(cfg, traj.target_slot)
    angle = sim_grasp_angles()[target_class]
    rec = ScriptedRecognizer(target_class, 0.9)  # confident about the reach's target
    unit = WristControlUnit(WristConfig(grasp_angles=sim_grasp_angles(), mode=mode))  # type: ignore[arg-type]
    loop = ControlLoop(arm.camera, arm.bus, rec, unit, clock=clock)
    ticks = [loop.run_once()]
    arm.start_reach(traj)
    loop.request_reset()
    while arm.reach_active or len(ticks) < 60:
        clock.advance(1 / 30)
        ticks.append(loop.run_once())
    loop.close_devices()
    assert rec.resets == 1
    return ticks, angle, arm


def test_sim_reach_ends_with_wrist_at_target_angle_when_confident() -> None:
    ticks, angle, arm = sim_reach_run("shared")
    assert angle != 0.0
    assert ticks[-1].frame is not None and ticks[-1].frame.rgb.shape == (64, 64, 3)
    assert ticks[-1].autonomy.state is AutonomyState.ACTIVE
    assert ticks[-1].arm.wrist_deg == pytest.approx(angle, abs=1.0)
    assert all(t.faults == () for t in ticks)
    assert arm.reaches_started == 1 and not arm.reach_active


def test_sim_manual_mode_never_moves_the_wrist_by_itself() -> None:
    ticks, _, _ = sim_reach_run("manual")
    assert max(abs(t.arm.wrist_deg) for t in ticks) < 0.5
    assert {t.command.wrist_deg for t in ticks} == {0.0}


def test_sim_loop_thread_renders_in_its_own_thread() -> None:
    arm = SimArm(SimArmConfig(width=32, height=32))
    got: list[Tick] = []
    done = threading.Event()

    def on_tick(t: Tick) -> None:
        got.append(t)
        if t.frame is not None and len(got) >= 3:
            done.set()

    unit = WristControlUnit(WristConfig(grasp_angles=sim_grasp_angles()))
    loop = ControlLoop(arm.camera, arm.bus, None, unit, rate_hz=60.0, on_tick=on_tick)
    loop.start()
    try:
        assert done.wait(60), [t.faults for t in got[-3:]]
    finally:
        loop.stop()
    assert not arm.connected
    assert got[-1].frame is not None and got[-1].arm.healthy


def test_the_loop_runs_its_next_cycle_just_after_a_heartbeat_expiry() -> None:
    """The deadman on the loop's own schedule: the cycle after a silent client's timeout
    starts right after it (EXPIRY_MARGIN_S), not up to one period later, and sends the
    held command before its camera read (which takes 20 ms here)."""
    loop, clock, _, bus, _ = make_loop(mode="manual", read_cost_s=0.02)
    sent_at: list[float] = []
    apply = bus.apply

    def timed_apply(cmd: ServoCommand) -> ArmState:
        sent_at.append(clock.t)
        return apply(cmd)

    bus.apply = timed_apply  # type: ignore[method-assign]
    loop.run_once()
    assert loop.next_cycle_at(clock.t + loop.period_s) == clock.t + loop.period_s
    loop.submit(InputEvent("keydown", "right"))
    pressed = clock.t
    loop.run_once()
    timeout = loop.unit.config.heartbeat_timeout_s
    expiry = pressed + timeout
    # Far from the expiry: the regular schedule; just before it: the expiry instead.
    assert loop.next_cycle_at(pressed + loop.period_s) == pressed + loop.period_s
    assert loop.next_cycle_at(expiry + loop.period_s / 2) == expiry + EXPIRY_MARGIN_S
    started = clock.t = expiry + EXPIRY_MARGIN_S
    n = len(bus.sent)
    tick = loop.run_once()
    assert loop.unit.held_keys == frozenset()
    # Sent twice: at the cycle's start (the deadman section), then after the read.
    assert "deadman" in tick.timings_ms
    assert len(bus.sent) == n + 2 and bus.sent[-2] == bus.sent[-1] == tick.command
    assert sent_at[-2] == started and sent_at[-1] == pytest.approx(started + 0.02)
    # 0.25 s at 60 °/s from 0°, and no further: released at the expiry itself.
    assert tick.command.wrist_deg == pytest.approx(timeout * 60.0)
    assert loop.next_cycle_at(clock.t + loop.period_s) == clock.t + loop.period_s
    assert "deadman" not in loop.run_once().timings_ms  # nothing left to expire


def test_a_timeout_that_passes_during_the_camera_read_is_sent_before_the_recognizer() -> None:
    """A cycle that starts just before a silent client's timeout (the read takes 20 ms
    here) releases the key when the read ends, before the recognizer runs: the held
    command goes out in a ``deadman`` section between read and infer, once."""
    loop, clock, _, bus, rec = make_loop(mode="manual", read_cost_s=0.02)
    sent_at: list[tuple[float, int]] = []
    apply = bus.apply

    def timed_apply(cmd: ServoCommand) -> ArmState:
        sent_at.append((clock.t, rec.steps))
        return apply(cmd)

    bus.apply = timed_apply  # type: ignore[method-assign]
    loop.run_once()
    loop.submit(InputEvent("keydown", "right"))
    pressed = clock.t
    loop.run_once()
    expiry = pressed + loop.unit.config.heartbeat_timeout_s
    started = clock.t = expiry - 0.005  # the timeout passes 5 ms into the read
    steps = rec.steps
    tick = loop.run_once()
    assert loop.unit.held_keys == frozenset()
    assert list(tick.timings_ms)[:3] == ["read", "deadman", "infer"]
    # Sent when the read ended, before the recognizer's step; then by the send section.
    assert sent_at[-2] == (pytest.approx(started + 0.02), steps)
    assert sent_at[-1][1] == steps + 1
    assert bus.sent[-2] == bus.sent[-1] == tick.command


def test_a_heartbeat_that_arrived_before_the_expiry_cycle_keeps_the_key() -> None:
    loop, clock, _, bus, _ = make_loop(mode="manual")
    loop.run_once()
    loop.submit(InputEvent("keydown", "right"))
    pressed = clock.t
    loop.run_once()
    timeout = loop.unit.config.heartbeat_timeout_s
    clock.t = pressed + timeout / 2
    loop.submit(InputEvent("heartbeat"))  # queued, not yet applied by a cycle
    clock.t = pressed + timeout + EXPIRY_MARGIN_S  # past the keydown's timeout
    n = len(bus.sent)
    tick = loop.run_once()
    assert loop.unit.held_keys == frozenset({"right"})
    assert "deadman" in tick.timings_ms  # it looked, took the heartbeat, released nothing
    assert len(bus.sent) == n + 1  # only the cycle's own send
