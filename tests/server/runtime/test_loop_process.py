"""The control loop in its own process (simulated arm, no model), behind the real app:
telemetry flows, keys and the per-connection deadman work, settings change in the loop
process, health comes from it, and stopping ends the process."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
from collections.abc import Iterator
from typing import Any

import pytest
from websockets.asyncio.client import connect

from server.app import ServerThread, create_app
from server.runtime.loop_process import LoopProcess, build_loop_process
from server.settings import load_config
from server.wire.protocol import ControlAck, TelemetryMessage
from tests.server.auth.helpers import bearer, login_token, make_auth


@pytest.fixture
def served(tmp_path: Any) -> Iterator[Any]:
    config = load_config(
        None,
        {"devices": "sim", "viser": False, "rate_hz": 30.0, "port": 0, "checkpoints": tmp_path},
    )
    lp = build_loop_process(config, require_model=False)
    auth = make_auth(tmp_path / "db")
    server = ServerThread(create_app(lp, auth=auth), host="127.0.0.1", port=0)
    lp.start()
    server.start()

    class S:
        pass

    s: Any = S()
    s.lp, s.server, s.auth = lp, server, auth
    s.url = server.url
    s.ws = server.url.replace("http://", "ws://")
    s.headers = bearer(login_token(auth, "op"))
    yield s
    server.stop()
    lp.stop()
    auth.close()


class _Session:
    """A stand-in study service with a session running: what the recorder records."""

    running_session_id = 7

    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def record(self, kind: str, data: dict[str, Any]) -> bool:
        self.events.append((kind, data))
        return True


def test_a_killed_loop_process_is_seen_at_once_said_everywhere_and_restarted_safely(
    served: Any,
) -> None:
    """kill -9 of the loop child: the pipe's end of file says so at once (no polling);
    health, telemetry, the camera and control all say the loop is down; a new loop
    process starts with the settings in force, held in an emergency stop; the running
    session notes the gap."""
    import signal
    import threading

    import httpx

    from server.backend import ESTOP_REFUSAL
    from server.study.recorder import ConsoleRecorder

    lp: LoopProcess = served.lp
    session = _Session()
    ConsoleRecorder(session).attach(lp)  # type: ignore[arg-type]
    down, checked, up = threading.Event(), threading.Event(), threading.Event()

    def on_loop(event: str, data: dict[str, Any]) -> None:
        if event == "down":
            down.set()
            checked.wait(60)  # holds the restart until the outage has been looked at
        else:
            up.set()

    lp.loop_listeners.append(on_loop)
    http = httpx.Client(headers=served.headers, timeout=30)
    r = http.put(f"{served.url}/api/settings", json={"threshold": 0.65})
    assert r.status_code == 200
    old_pid = lp.loop_pid

    async def main() -> None:
        async with (
            connect(f"{served.ws}/ws/telemetry", additional_headers=served.headers) as tel,
            connect(f"{served.ws}/ws/control", additional_headers=served.headers) as ctl,
        ):
            assert json.loads(await tel.recv())["type"] == "hello"
            await _tick(tel)
            assert old_pid is not None
            os.kill(old_pid, signal.SIGKILL)
            assert await asyncio.to_thread(down.wait, 30)
            try:
                h = (await asyncio.to_thread(http.get, f"{served.url}/api/health")).json()
                assert h["status"] == "degraded" and h["loop_rate_hz"] == 0.0
                assert any("control-loop process exited (code -9)" in f for f in h["faults"])
                cam = await asyncio.to_thread(http.get, f"{served.url}/api/camera.jpg")
                assert cam.status_code == 503 and "control loop down" in cam.json()["detail"]
                while (m := json.loads(await tel.recv()))["type"] == "telemetry":
                    pass  # ticks sent before the loop died
                assert m["type"] == "error" and "control loop down" in m["error"]
                await ctl.send(json.dumps({"type": "keydown", "key": "left"}))
                ack = ControlAck.model_validate_json(await ctl.recv())
                assert not ack.ok and ack.error is not None and "exited" in ack.error
            finally:
                checked.set()
            assert await asyncio.to_thread(up.wait, 120)
            await _tick(tel)  # telemetry flows again on the same socket
            await ctl.send(json.dumps({"type": "keydown", "key": "left"}))
            ack = ControlAck.model_validate_json(await ctl.recv())
            assert not ack.ok and ack.error == ESTOP_REFUSAL  # the safe state

    try:
        asyncio.run(main())
        assert lp.loop_pid != old_pid and lp.running and lp.restarts == 1
        assert lp.get_settings().threshold == 0.65
        h = http.get(f"{served.url}/api/health").json()
        assert h["status"] == "degraded" and any("restarted" in w for w in h["warnings"])
        loop_events = [d for k, d in session.events if k == "loop"]
        assert [e["state"] for e in loop_events] == ["down", "up"]
        assert "code -9" in loop_events[0]["reason"] and loop_events[1]["gap_s"] > 0
        r = http.put(f"{served.url}/api/settings", json={"threshold": 0.7})
        assert r.status_code == 200 and r.json()["threshold"] == 0.7  # the new loop answers
    finally:
        http.close()


async def _tick(tel: Any) -> TelemetryMessage:
    while True:
        m = json.loads(await tel.recv())
        if m["type"] == "telemetry":
            return TelemetryMessage.model_validate(m)


def test_the_loop_runs_in_another_process_and_answers_through_the_app(served: Any) -> None:
    lp: LoopProcess = served.lp
    assert lp.loop_pid is not None and lp.loop_pid != os.getpid()

    async def main() -> None:
        async with (
            connect(f"{served.ws}/ws/telemetry", additional_headers=served.headers) as tel,
            connect(f"{served.ws}/ws/control", additional_headers=served.headers) as ctl,
        ):
            hello = json.loads(await tel.recv())
            assert hello["type"] == "hello" and hello["targets"]
            first = await _tick(tel)
            await ctl.send(json.dumps({"type": "keydown", "key": "right"}))
            assert ControlAck.model_validate_json(await ctl.recv()).ok
            m = first
            while m.wrist.commanded_deg <= first.wrist.commanded_deg + 5:
                m = await _tick(tel)  # turning while held
            # Silent now: the deadman in the loop process releases →, and says so.
            seen: list[float] = []
            while len(seen) < 6 or len(set(seen[-5:])) != 1:
                seen.append((await _tick(tel)).wrist.commanded_deg)
            await ctl.send(json.dumps({"type": "heartbeat"}))
            ack = ControlAck.model_validate_json(await ctl.recv())
            assert ack.released == ["right"]
            await ctl.send(json.dumps({"type": "select_target", "target": 99}))
            assert not ControlAck.model_validate_json(await ctl.recv()).ok

    asyncio.run(main())
    import httpx

    with httpx.Client(headers=served.headers, timeout=30) as http:
        r = http.put(f"{served.url}/api/settings", json={"threshold": 0.7, "dwell_frames": 2})
        assert r.status_code == 200 and r.json()["threshold"] == 0.7
        assert http.get(f"{served.url}/api/settings").json()["dwell_frames"] == 2
        assert http.put(f"{served.url}/api/settings", json={"model": "bgru"}).status_code == 409
        h = http.get(f"{served.url}/api/health").json()
        assert h["ticks"] > 0 and h["devices"] == "sim" and h["telemetry_clients"] == 0


def test_stop_ends_the_loop_process(tmp_path: Any) -> None:
    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False)
    lp.start()
    proc = lp._proc
    assert proc.is_alive()
    lp.stop()
    # Gone after stop(), whatever it took. (Normally a clean exit, code 0; once in a full
    # test run the process outlived both the stop message and SIGTERM, and stop() now
    # kills it as a last resort.)
    assert not lp.running and proc.exitcode in (0, None)  # None: reaped elsewhere


def test_a_dead_loop_process_shows_in_health_and_refuses_input(tmp_path: Any) -> None:
    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False, restart=False)
    lp.start()
    try:
        lp._proc.kill()
        assert lp._reader is not None
        lp._reader.join(30)  # the reader ends when the pipe closes
        h = lp.health()
        assert h.status == "degraded"
        assert any("control-loop process exited" in f for f in h.faults)
        from server.wire.protocol import KeyDown

        ack = lp.control(KeyDown(type="keydown", key="left"), source="x/1")
        assert not ack.ok and ack.error is not None and "exited" in ack.error
    finally:
        lp.stop()


class _PresetView:
    """A stand-in 3-D view: started and stopped with the backend, with two presets."""

    url = None

    def __init__(self) -> None:
        self.camera_presets = {
            "overview": ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
            "top": ((0, 0, 2), (0, 0, 0)),
        }

    def start(self) -> None: ...

    def stop(self) -> None: ...


def test_hello_carries_the_view_presets_with_the_loop_in_its_own_process(tmp_path: Any) -> None:
    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = build_loop_process(config, require_model=False)
    lp.add_view(_PresetView())
    lp.start()
    try:
        hello = lp.hello()
    finally:
        lp.stop()
    assert [p.name for p in hello.view_presets] == ["overview", "top"]
    assert hello.view_presets[0].position == [1.0, 2.0, 3.0]


def _die_at_start(*args: Any) -> None:
    """Runs in the child process instead of the control loop: dies without a word."""
    os._exit(3)


def test_a_loop_process_that_dies_at_start_is_a_clear_error(tmp_path: Any) -> None:
    from core.errors import UserError

    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False, child_main=_die_at_start)
    with pytest.raises(UserError, match=r"exited during start-up \(exit code 3\)"):
        lp.start()


def _send_ready(config: Any, conn: Any) -> None:
    """What a loop process reports once it runs (no model, no targets)."""
    settings = config.wire_settings().model_dump()
    conn.send(
        (
            "ready",
            {"class_names": [], "targets": [], "settings": settings, "demo": False, "model": None},
        )
    )


def _hang_after_ready(config: Any, require_model: bool, conn: Any, inputs: Any) -> None:
    """Runs in the child instead of the control loop: reports ready, then ignores the stop
    message and SIGTERM (as a loop stuck in a driver would)."""
    import faulthandler
    import signal
    import time

    from server.runtime.loop_process import DUMP_SIGNAL

    faulthandler.register(DUMP_SIGNAL, all_threads=True)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _send_ready(config, conn)
    while True:
        time.sleep(0.05)


def test_a_loop_process_that_ignores_stop_and_sigterm_is_killed_and_diagnosed(
    tmp_path: Any, caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False, child_main=_hang_after_ready)
    lp.STOP_WAIT_S = lp.TERM_WAIT_S = 1.0
    lp.start()
    proc = lp._proc
    lp.stop()
    assert not lp.running and proc.exitcode in (-9, None)  # SIGKILL (None: reaped elsewhere)
    text = caplog.text
    assert "did not stop within 1 s (state " in text and "ignored SIGTERM (state " in text
    # the child's threads' stacks, from faulthandler on the dump signal
    assert "_hang_after_ready" in capfd.readouterr().err


def test_the_tick_mailbox_keeps_a_short_fifo_and_never_blocks() -> None:
    """Ticks wait in order for a held-up sender (recordings stay complete); past the depth
    the oldest go, counted, and the newest health is never lost with them."""
    import threading

    from server.runtime.loop_process import _Mailbox

    box = _Mailbox(depth=3)
    box.put("s0", None, "h0", {})  # type: ignore[arg-type]
    box.put("s1", None, None, {"a": {"ArrowLeft"}})  # type: ignore[arg-type]
    got = box.take()
    assert got is not None
    assert [i[0] for i in got[0]] == ["s0", "s1"] and got[1] == {"a": {"ArrowLeft"}}
    for k in range(5):  # the sender is away: 5 ticks into a 3-deep box
        box.put(f"t{k}", None, "h-old" if k == 1 else None, {"b": {f"k{k}"}})  # type: ignore[arg-type]
    assert box.dropped == 2
    got = box.take()
    assert got is not None
    items, released = got
    assert [i[0] for i in items] == ["t2", "t3", "t4"]
    assert items[0][2] == "h-old"  # health of a dropped tick moves to the oldest kept one
    assert released == {"b": {"k0", "k1", "k2", "k3", "k4"}}
    done: list[object] = []
    t = threading.Thread(target=lambda: done.append(box.take()))
    t.start()
    box.close()
    t.join(5)
    assert done == [None]
    with pytest.raises(ValueError, match="depth"):
        _Mailbox(depth=0)


def _exit_soon_after_ready(config: Any, require_model: bool, conn: Any, inputs: Any) -> None:
    """Runs in the child instead of the control loop: reports ready, exits 0.3 s later."""
    import time

    _send_ready(config, conn)
    time.sleep(0.3)


def test_a_loop_process_reaped_elsewhere_counts_as_stopped(
    tmp_path: Any, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Something else in the process collects the child's exit status first (as happened in
    full test runs): waitpid then fails with ECHILD and is_alive() says "alive" for ever.
    stop() must still see that the child is gone, at once, and must not signal its pid
    (which another process may reuse)."""
    import time
    from multiprocessing.connection import wait

    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False, child_main=_exit_soon_after_ready, restart=False)
    real_waitpid = os.waitpid
    reaped_elsewhere: set[int] = set()

    def waitpid(pid: int, flags: int) -> tuple[int, int]:
        if pid in reaped_elsewhere:
            raise ChildProcessError(10, "No child processes")
        return real_waitpid(pid, flags)

    monkeypatch.setattr(os, "waitpid", waitpid)
    lp.start()
    proc = lp._proc
    assert proc.pid is not None
    reaped_elsewhere.add(proc.pid)
    assert wait([proc.sentinel], 10)  # the child has exited
    assert proc.is_alive()  # ... but multiprocessing cannot tell
    t0 = time.monotonic()
    lp.stop()
    assert time.monotonic() - t0 < 2.0
    assert not lp.running
    assert "collected elsewhere" in caplog.text and "SIGTERM" not in caplog.text
    reaped_elsewhere.clear()
    # No zombie left behind: reap it, unless it is already gone (in a full test run an
    # earlier test of this worker can leave SIGCHLD ignored, and the kernel then reaps
    # every child by itself: waitpid says ECHILD).
    with contextlib.suppress(ChildProcessError):
        real_waitpid(proc.pid, 0)


def test_an_emergency_stop_refuses_keys_and_reaches_with_a_reason(tmp_path: Any) -> None:
    """With the loop in its own process (``grasp serve``, ``grasp demo``) as in this one:
    during an emergency stop a key press, a target and a scripted run are refused, so
    the page can say why nothing moves; releases, stop_run and re-arm go through."""
    from server.backend import ESTOP_REFUSAL
    from server.wire.protocol import (
        EmergencyStop,
        KeyDown,
        KeyUp,
        Rearm,
        ScriptedRun,
        SelectTarget,
        StopRun,
    )

    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False)
    lp.start()
    try:
        assert lp.control(EmergencyStop(type="estop"), source="x/1").ok
        for msg in (
            KeyDown(type="keydown", key="right"),
            KeyDown(type="keydown", key="space"),
            SelectTarget(type="select_target", target=0),
            ScriptedRun(type="scripted_run"),
        ):
            ack = lp.control(msg, source="x/1")
            assert not ack.ok and ack.error == ESTOP_REFUSAL, msg
        assert lp.control(KeyUp(type="keyup", key="right"), source="x/1").ok
        assert lp.control(StopRun(type="stop_run"), source="x/1").ok
        assert lp.control(Rearm(type="rearm"), source="x/1").ok
        assert lp.control(KeyDown(type="keydown", key="right"), source="x/1").ok
    finally:
        lp.stop()


def test_control_forwards_the_receipt_stamp_it_is_given(tmp_path: Any) -> None:
    """The loop process applies a message with the time the web process received it
    (``at``), not the later time it was forwarded; without one it stamps it now."""
    import time

    from server.wire.protocol import Heartbeat, KeyDown

    config = load_config(
        None, {"devices": "sim", "viser": False, "port": 0, "checkpoints": tmp_path}
    )
    lp = LoopProcess(config, require_model=False)  # not started: read its input pipe
    try:
        received = time.monotonic() - 1.0
        assert lp.control(KeyDown(type="keydown", key="left"), source="x/1", at=received).ok
        kind, msg, source, at = lp._child_inputs.recv()
        assert (kind, msg.type, source, at) == ("control", "keydown", "x/1", received)
        before = time.monotonic()
        assert lp.control(Heartbeat(type="heartbeat"), source="x/1").ok
        after = time.monotonic()
        *_, at = lp._child_inputs.recv()
        assert before <= at <= after
    finally:
        for c in (lp._conn, lp._inputs, lp._child_conn, lp._child_inputs):
            c.close()
