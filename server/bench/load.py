"""``grasp bench load``: the control loop's rate and the deadman stop time while the web
server is under load (login flood + telemetry observers).

The console runs on the simulated arm behind a real uvicorn on 127.0.0.1, with its
control loop in its own process (``server.runtime.loop_process``; ``--in-process``: as a thread
of the web server's process, for comparison). A separate process (so that the load's
own Python does not share this process's GIL) runs ``flooders`` clients that send failed logins
(``POST /api/login`` with random usernames and a wrong password) as fast as the server
answers, and ``observers`` WebSocket clients that read ``/ws/telemetry``. Meanwhile this
process measures:

* the loop rate (cycles / wall time) and overruns over the run;
* the deadman stop time, ``trials`` times: a control client holds an arrow key for
  0.5 s sending heartbeats every 50 ms, then goes silent; the stop time runs from the
  moment its last message was sent to the first telemetry tick at the final commanded
  wrist angle (the server releases the key ``heartbeat_timeout_s`` after the last
  input; the claim is that bound plus one loop cycle). A negative time means the key
  was released before the client went silent: its heartbeats reached the server too
  late.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import multiprocessing as mp
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

from websockets.asyncio.client import connect

from server.wire.protocol import ModelName

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- load process


async def _load(
    base: str, token: str, flooders: int, observers: int, ready: Any, stop: Any
) -> dict[str, Any]:
    import httpx

    statuses: dict[str, int] = {}
    telemetry = [0]
    ws_url = base.replace("http://", "ws://") + f"/ws/telemetry?access_token={token}"

    async def flood(client: httpx.AsyncClient) -> None:
        while not stop.is_set():
            body = {"username": "x" + secrets.token_hex(6), "password": "wrong-password"}
            try:
                r = await client.post(f"{base}/api/login", json=body)
                key = str(r.status_code)
            except httpx.HTTPError as e:
                key = type(e).__name__
            statuses[key] = statuses.get(key, 0) + 1

    async def observe() -> None:
        async with connect(ws_url, max_queue=None) as ws:
            await ws.recv()  # hello
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 1.0)
                except TimeoutError:
                    continue
                telemetry[0] += 1

    async with httpx.AsyncClient(timeout=30.0) as client:
        tasks = [asyncio.create_task(observe()) for _ in range(observers)]
        await asyncio.sleep(0)  # let the observers connect before the flood starts
        tasks += [asyncio.create_task(flood(client)) for _ in range(flooders)]
        ready.set()
        while not stop.is_set():
            await asyncio.sleep(0.1)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return {"login_statuses": statuses, "telemetry_messages": telemetry[0]}


def _load_main(
    base: str, token: str, flooders: int, observers: int, ready: Any, stop: Any, out: Any
) -> None:
    out.put(asyncio.run(_load(base, token, flooders, observers, ready, stop)))


# --------------------------------------------------------------------------- deadman


async def _deadman_trials(ws_base: str, token: str, trials: int, hold_s: float) -> list[float]:
    """Stop times in seconds (see the module docstring); negative when the key was
    released before the client went silent (its heartbeats arrived too late)."""
    out: list[float] = []
    q = f"?access_token={token}"
    async with (
        connect(f"{ws_base}/ws/telemetry{q}", max_queue=None) as tel,
        connect(f"{ws_base}/ws/control{q}") as ctl,
    ):
        await tel.recv()  # hello
        reader = asyncio.create_task(_ticks(tel))
        try:
            for i in range(trials):
                key = "right" if i % 2 == 0 else "left"
                pressed_at = time.monotonic()
                await ctl.send(json.dumps({"type": "keydown", "key": key}))
                await ctl.recv()
                silent_at = pressed_at
                while time.monotonic() < pressed_at + hold_s:
                    await asyncio.sleep(0.05)
                    silent_at = time.monotonic()  # stamped before it is sent
                    await ctl.send(json.dumps({"type": "heartbeat"}))
                    await ctl.recv()
                # Wait until the wrist has not moved for half a second of ticks.
                ticks = _TICKS
                while True:
                    await asyncio.sleep(0.1)
                    after = [(t, d) for t, d in ticks if t >= pressed_at]
                    if after and after[-1][0] - _last_change(after, pressed_at) > 0.5:
                        break
                out.append(_last_change(after, pressed_at) - silent_at)
                await ctl.send(json.dumps({"type": "keyup", "key": key}))
                await ctl.recv()
                _TICKS.clear()
        finally:
            reader.cancel()
    return out


_TICKS: list[tuple[float, float]] = []  # (tick time, commanded wrist angle)


async def _ticks(tel: Any) -> None:
    while True:
        m = json.loads(await tel.recv())
        if m.get("type") == "telemetry":
            _TICKS.append((float(m["t"]), float(m["wrist"]["commanded_deg"])))


def _last_change(ticks: list[tuple[float, float]], since: float) -> float:
    """Time of the first tick at the final angle (the last change)."""
    changed = since
    for (_, d0), (t1, d1) in itertools.pairwise(ticks):
        if d1 != d0:
            changed = t1
    return changed


# --------------------------------------------------------------------------- the run


def _latest_tick(console: Any) -> tuple[float, int, int]:
    """(time, index, overruns so far) of the newest tick the web side has received."""
    got = console.hub.latest()
    if got is None:
        raise RuntimeError("no tick received from the control loop")
    tick = got[1].tick
    return float(tick.t), int(tick.index), int(tick.overruns)


def run_load_bench(
    *,
    seconds: float = 15.0,
    flooders: int = 16,
    observers: int = 20,
    trials: int = 5,
    rate_hz: float = 30.0,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
    in_process: bool = False,
) -> dict[str, Any]:
    """Run the benchmark; returns the report as a dict (see the module docstring).
    ``in_process`` runs the loop as a thread of the web server's process (as before
    ``server.runtime.loop_process``), for comparison."""
    from server.app import ServerThread, create_app
    from server.auth.service import Auth
    from server.bench.console import bench_backend
    from server.db.engine import sqlite_url

    console = bench_backend(
        rate_hz=rate_hz, model=model, checkpoints=checkpoints, in_process=in_process
    )
    tmp = tempfile.TemporaryDirectory(prefix="grasp-bench-")
    auth = Auth.open(sqlite_url(Path(tmp.name) / "bench.db"))
    pw_obs, pw_op = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
    auth.users.add("bench-observer", pw_obs, "observer")
    auth.users.add("bench-operator", pw_op, "operator")
    obs_token, _ = auth.login("bench-observer", pw_obs)
    op_token, _ = auth.login("bench-operator", pw_op)
    server = ServerThread(create_app(console, auth=auth), host="127.0.0.1", port=0)
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(
        target=_load_main,
        args=(server.url, obs_token, flooders, observers, ready, stop, out),
        name="grasp-bench-load",
        daemon=True,
    )
    try:
        console.start()
        server.start()
        proc.start()
        if not ready.wait(60):
            raise RuntimeError("the load process did not start within 60 s")
        s0 = _latest_tick(console)
        t0 = time.monotonic()
        ws_base = server.url.replace("http://", "ws://")
        stops = asyncio.run(_deadman_trials(ws_base, op_token, trials, hold_s=0.5))
        left = seconds - (time.monotonic() - t0)
        if left > 0:
            time.sleep(left)  # the load keeps running; only the loop is measured now
        s1 = _latest_tick(console)
        wall = s1[0] - s0[0]  # loop clock between the two ticks
        h1 = console.health()
        stop.set()
        load = out.get(timeout=60)
        proc.join(30)
    finally:
        stop.set()
        if proc.is_alive():
            proc.terminate()
        server.stop()
        console.stop()
        auth.close()
        tmp.cleanup()
    cycles = s1[1] - s0[1]
    period = 1.0 / rate_hz
    return {
        "target_rate_hz": rate_hz,
        "seconds": wall,
        "flooders": flooders,
        "observers": observers,
        "recognizer": h1.model,
        "loop": "thread of the web process" if in_process else "own process",
        "loop_rate_hz": cycles / wall,
        "loop_overruns": s1[2] - s0[2],
        "loop_cycles": cycles,
        "heartbeat_timeout_s": console.config.heartbeat_timeout_s,
        "deadman_stop_s": stops,
        "deadman_bound_s": console.config.heartbeat_timeout_s + period,
        "logins_per_s": sum(load["login_statuses"].values()) / wall,
        "login_statuses": load["login_statuses"],
        "observer_rate_hz": load["telemetry_messages"] / max(observers, 1) / wall,
    }


def format_report(r: dict[str, Any]) -> str:
    rec = r["recognizer"] or "none (no shipped model installed: loop without inference)"
    stops = r["deadman_stop_s"]
    worst = max(stops) if stops else float("nan")
    early = sum(1 for x in stops if x < 0)
    statuses = ", ".join(f"{k}: {v}" for k, v in sorted(r["login_statuses"].items()))
    return "\n".join(
        [
            f"load benchmark: sim devices, recognizer {rec}, loop ({r['loop']}) target "
            f"{r['target_rate_hz']:g} Hz, {r['seconds']:.1f} s",
            f"load: {r['flooders']} login-flood clients ({r['logins_per_s']:.0f} logins/s; "
            f"{statuses}), {r['observers']} telemetry observers "
            f"({r['observer_rate_hz']:.1f} msg/s each)",
            f"loop rate {r['loop_rate_hz']:.2f} Hz, {r['loop_overruns']} overruns "
            f"in {r['loop_cycles']} cycles",
            "deadman stop (last input → wrist stopped): "
            + ", ".join(f"{1e3 * s:.0f}" for s in stops)
            + f" ms; worst {1e3 * worst:.0f} ms, bound {1e3 * r['deadman_bound_s']:.0f} ms "
            f"(timeout {1e3 * r['heartbeat_timeout_s']:.0f} ms + one cycle); "
            f"{early} released early (negative: heartbeats arrived late)",
        ]
    )
