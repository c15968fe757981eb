"""``grasp bench load``: the control loop's rate, the deadman stop time and legitimate
logins while the web server is under load (login flood + telemetry observers), against
the same measurements without load in the same run.

The console runs on the simulated arm behind a real uvicorn on 127.0.0.1, with its
control loop in its own process (``server.runtime.loop_process``; ``--in-process``: as a
thread of the web server's process, for comparison). Three kinds of process stand for
the clients, each with its own interpreter (so that no client shares a GIL with the
server or with another kind of client):

* the **load process** runs ``flooders`` clients that send failed logins
  (``POST /api/login`` with random usernames and a wrong password, from 127.0.0.1) as
  fast as the server answers, and ``observers`` WebSocket clients that read
  ``/ws/telemetry``;
* the **operator process** (one per phase) is the operator's browser: a control client
  that presses an arrow key, sends a heartbeat every ``heartbeat_s`` (like the page's
  control worker: without waiting for the ack) for ``hold_s``, then goes silent; and a
  clinician who logs in with the right password from another address (127.0.0.2) every
  ``login_every_s``.

The run has two phases: **idle** (no load; ``idle_trials`` deadman trials and at least
``idle_seconds``) and **load** (the load process running; ``trials`` deadman trials and
at least ``seconds``). For each phase it reports

* the loop rate (cycles / loop-clock time between two ticks) and overruns; the loaded
  rate over the idle rate is the *loop rate ratio*;
* the deadman stop times: from the moment the control client's last message was sent to
  the moment the loop sent the servos the final commanded wrist angle (the first tick at
  that angle: its loop time ``t`` plus its read, infer and control sections, or its
  ``deadman`` section when it has one; the same monotonic clock). The server releases
  the key ``heartbeat_timeout_s`` after the last input; the claimed bound is that plus
  one loop cycle. p50/p95/max, how many exceed the bound, and *early releases*: an ack
  of a message sent while the key was held reported the key released, or the wrist
  stopped less than ``heartbeat_timeout_s`` after the client's last message (so the
  loop released the key before that message reached it: a live key released, its
  heartbeats were late);
* the heartbeat round trip (sent → its ack received): what the web process adds before
  an input reaches the loop, at most;
* the legitimate logins: tries, successes (HTTP 200) and their p95 time.

The report also gives the CPU count and the load average before the run: the numbers
are only comparable on a machine that is otherwise quiet.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import json
import logging
import math
import multiprocessing as mp
import os
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

from websockets.asyncio.client import connect

from server.wire.protocol import ModelName

log = logging.getLogger(__name__)

#: Address the legitimate logins come from (the flood comes from 127.0.0.1).
CLINICIAN_ADDRESS = "127.0.0.2"
#: How long the wrist must stay still for a trial's stop to count as final.
STILL_S = 0.5
#: The loop sections that run before a tick's command is sent (server.control.loop).
SECTIONS = ("read", "infer", "control")
#: A trial that has not seen the wrist stop within this long fails the run.
TRIAL_TIMEOUT_S = 20.0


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
        got = await asyncio.gather(*tasks, return_exceptions=True)
    errors = [
        f"{type(e).__name__}: {e}"
        for e in got
        if isinstance(e, BaseException) and not isinstance(e, asyncio.CancelledError)
    ]
    return {"login_statuses": statuses, "telemetry_messages": telemetry[0], "errors": errors}


def _load_main(
    base: str,
    token: str,
    flooders: int,
    observers: int,
    ready: Any,
    stop: Any,
    out: Any,
    nice: int = 0,
) -> None:
    if nice:
        os.nice(nice)  # raising one's own niceness needs no privilege
    out.put(asyncio.run(_load(base, token, flooders, observers, ready, stop)))


# --------------------------------------------------------------------------- operator


def _sent_after(latency_ms: dict[str, float]) -> list[str]:
    """The loop sections of a tick's ``latency_ms`` (in the order they ran) that had
    ended when its command went to the servos: those up to its ``deadman`` section
    when it had one (the held command went out there), else read, infer and control."""
    names = [k for k in latency_ms if k.startswith("loop.")]
    if "loop.deadman" in names:
        return names[: names.index("loop.deadman") + 1]
    return [f"loop.{k}" for k in SECTIONS if f"loop.{k}" in latency_ms]


class _Ticks:
    """Telemetry ticks as (when the tick's command went to the servos, commanded wrist
    angle), read by a task: the tick's loop time ``t`` plus the sections before the
    send (``_sent_after``)."""

    def __init__(self) -> None:
        self.items: list[tuple[float, float]] = []

    async def read(self, tel: Any) -> None:
        while True:
            m = json.loads(await tel.recv())
            if m.get("type") == "telemetry":
                lat = m["latency_ms"]
                sent = float(m["t"]) + sum(lat[k] for k in _sent_after(lat)) / 1e3
                self.items.append((sent, float(m["wrist"]["commanded_deg"])))
            elif m.get("type") == "error":
                raise RuntimeError(f"telemetry error: {m}")


class _Acks:
    """Acks of the control socket, matched in order to what was sent."""

    def __init__(self) -> None:
        self.sent: collections.deque[tuple[str, float]] = collections.deque()
        self.rtt_s: list[float] = []  # heartbeats: sent → ack received
        self.released: list[tuple[float, list[str]]] = []  # (send time, keys released)
        self.refused: list[str] = []

    async def read(self, ctl: Any) -> None:
        while True:
            m = json.loads(await ctl.recv())
            now = time.monotonic()
            kind, sent_at = self.sent.popleft()
            if kind == "heartbeat":
                self.rtt_s.append(now - sent_at)
            if not m.get("ok", False):
                self.refused.append(f"{kind}: {m.get('error')}")
            if m.get("released"):
                self.released.append((sent_at, list(m["released"])))


async def _send(ctl: Any, acks: _Acks, msg: dict[str, Any]) -> float:
    at = time.monotonic()  # stamped before it is sent
    acks.sent.append((msg["type"], at))
    await ctl.send(json.dumps(msg))
    return at


def _alive(*tasks: asyncio.Task[Any]) -> None:
    """Raise what a reader task died of (a closed socket must fail the run, not hang it)."""
    for t in tasks:
        if t.done():
            e = t.exception()
            raise RuntimeError(f"a client socket failed: {type(e).__name__}: {e}") from e


def _last_change(ticks: list[tuple[float, float]], since: float) -> float:
    """Time of the first tick at the final angle (the last change)."""
    changed = since
    for (_, d0), (t1, d1) in itertools.pairwise(ticks):
        if d1 != d0:
            changed = t1
    return changed


async def _deadman_trials(
    ws_base: str, token: str, trials: int, hold_s: float, heartbeat_s: float, timeout_s: float
) -> dict[str, Any]:
    q = f"?access_token={token}"
    stops: list[float] = []
    early: list[int] = []  # trial numbers with a live key released
    ticks, acks = _Ticks(), _Acks()
    async with (
        connect(f"{ws_base}/ws/telemetry{q}", max_queue=None) as tel,
        connect(f"{ws_base}/ws/control{q}") as ctl,
    ):
        await tel.recv()  # hello
        readers = (asyncio.create_task(ticks.read(tel)), asyncio.create_task(acks.read(ctl)))
        try:
            for i in range(trials):
                key = "right" if i % 2 == 0 else "left"
                ticks.items.clear()
                n_released = len(acks.released)
                pressed_at = await _send(ctl, acks, {"type": "keydown", "key": key})
                silent_at = pressed_at
                beat = pressed_at
                while True:  # a fixed schedule, like setInterval
                    beat += heartbeat_s
                    if beat > pressed_at + hold_s:
                        break
                    await asyncio.sleep(max(0.0, beat - time.monotonic()))
                    _alive(*readers)
                    silent_at = await _send(ctl, acks, {"type": "heartbeat"})
                deadline = time.monotonic() + TRIAL_TIMEOUT_S
                while True:  # until the wrist has not moved for STILL_S of ticks
                    await asyncio.sleep(0.1)
                    _alive(*readers)
                    after = [(t, d) for t, d in ticks.items if t >= pressed_at]
                    if after and after[-1][0] - _last_change(after, pressed_at) > STILL_S:
                        break
                    if time.monotonic() > deadline:
                        raise RuntimeError(
                            f"deadman trial {i}: the wrist did not stop within "
                            f"{TRIAL_TIMEOUT_S:.0f} s ({len(after)} ticks seen)"
                        )
                stop = _last_change(after, pressed_at) - silent_at
                stops.append(stop)
                live = [
                    k for at, keys in acks.released[n_released:] if at <= silent_at for k in keys
                ]
                # Released sooner than the timeout after the last message: the loop had
                # not got that message yet, so it released a key whose client was alive.
                if stop < timeout_s or key in live:
                    early.append(i)
                await _send(ctl, acks, {"type": "keyup", "key": key})
                while acks.sent:  # every ack in, so the next trial starts clean
                    await asyncio.sleep(0.01)
                    _alive(*readers)
        finally:
            for t in readers:
                t.cancel()
    return {
        "stops_s": stops,
        "early": early,
        "heartbeat_rtt_s": acks.rtt_s,
        "refused": acks.refused[:10],
    }


async def _logins(
    base: str, username: str, password: str, every_s: float, stop: asyncio.Event
) -> list[tuple[str, float]]:
    """Right-password logins from :data:`CLINICIAN_ADDRESS`: (status, seconds) each."""
    import httpx

    out: list[tuple[str, float]] = []
    transport = httpx.AsyncHTTPTransport(local_address=CLINICIAN_ADDRESS)
    async with httpx.AsyncClient(transport=transport, timeout=30.0) as client:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                r = await client.post(
                    f"{base}/api/login", json={"username": username, "password": password}
                )
                status = str(r.status_code)
            except httpx.HTTPError as e:
                status = type(e).__name__
            out.append((status, time.monotonic() - t0))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), max(0.0, t0 + every_s - time.monotonic()))
    return out


async def _operator(p: dict[str, Any]) -> dict[str, Any]:
    stop = asyncio.Event()
    logins = asyncio.create_task(
        _logins(p["base"], p["username"], p["password"], p["login_every_s"], stop)
    )
    try:
        dm = await _deadman_trials(
            p["base"].replace("http://", "ws://"),
            p["token"],
            p["trials"],
            p["hold_s"],
            p["heartbeat_s"],
            p["timeout_s"],
        )
    finally:
        stop.set()
    dm["logins"] = await logins
    return dm


def _operator_main(p: dict[str, Any], out: Any) -> None:
    try:
        out.put(asyncio.run(_operator(p)))
    except BaseException as e:
        out.put({"error": f"{type(e).__name__}: {e}"})
        raise


# --------------------------------------------------------------------------- the run


def _latest_tick(console: Any) -> tuple[float, int, int]:
    """(time, index, overruns so far) of the newest tick the web side has received."""
    got = console.hub.latest()
    if got is None:
        raise RuntimeError("no tick received from the control loop")
    tick = got[1].tick
    return float(tick.t), int(tick.index), int(tick.overruns)


def _pct(xs: list[float], q: float) -> float:
    """The ``q``-th percentile (nearest rank) of ``xs``; NaN when empty."""
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))]


def summarize_stops(stops: list[float], early: list[int], bound_s: float) -> dict[str, Any]:
    """The deadman distribution: p50/p95/max of the stop times, how many exceed the bound
    and how many trials released a live key."""
    return {
        "trials": len(stops),
        "p50_s": _pct(stops, 50),
        "p95_s": _pct(stops, 95),
        "max_s": max(stops) if stops else math.nan,
        "over_bound": sum(1 for s in stops if s > bound_s),
        "early_releases": len(early),
        "stops_s": stops,
    }


def _phase(
    ctx: Any,
    console: Any,
    params: dict[str, Any],
    min_seconds: float,
    bound_s: float,
) -> dict[str, Any]:
    """Run one operator process (deadman trials + logins) and measure the loop meanwhile."""
    out = ctx.Queue()
    s0 = _latest_tick(console)
    t0 = time.monotonic()
    proc = ctx.Process(target=_operator_main, args=(params, out), name="grasp-bench-operator")
    proc.start()
    try:
        got = out.get(timeout=params["trials"] * (TRIAL_TIMEOUT_S + 5) + 120)
    finally:
        proc.join(30)
        if proc.is_alive():
            proc.terminate()
    if "error" in got:
        raise RuntimeError(f"the operator process failed: {got['error']}")
    left = min_seconds - (time.monotonic() - t0)
    if left > 0:
        time.sleep(left)
    s1 = _latest_tick(console)
    wall = s1[0] - s0[0]
    cycles = s1[1] - s0[1]
    logins = got["logins"]
    ok = [dt for status, dt in logins if status == "200"]
    statuses: dict[str, int] = {}
    for status, _ in logins:
        statuses[status] = statuses.get(status, 0) + 1
    rtt = got["heartbeat_rtt_s"]
    return {
        "seconds": wall,
        "loop_rate_hz": cycles / wall,
        "loop_cycles": cycles,
        "loop_overruns": s1[2] - s0[2],
        "deadman": summarize_stops(got["stops_s"], got["early"], bound_s),
        "heartbeat_rtt_s": {"p50": _pct(rtt, 50), "p95": _pct(rtt, 95), "max": max(rtt)}
        if rtt
        else None,
        "refused": got["refused"],
        "logins": {
            "tries": len(logins),
            "ok": len(ok),
            "success_rate": len(ok) / len(logins) if logins else math.nan,
            "statuses": statuses,
            "p95_s": _pct(ok, 95),
        },
    }


def run_load_bench(
    *,
    seconds: float = 15.0,
    idle_seconds: float = 5.0,
    flooders: int = 16,
    observers: int = 20,
    trials: int = 20,
    idle_trials: int = 10,
    hold_s: float = 0.5,
    heartbeat_s: float = 0.1,
    login_every_s: float = 0.5,
    rate_hz: float = 30.0,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
    in_process: bool = False,
    load_nice: int = 0,
    **overrides: Any,
) -> dict[str, Any]:
    """Run the benchmark; returns the report as a dict (see the module docstring).
    ``in_process`` runs the loop as a thread of the web server's process (as before
    ``server.runtime.loop_process``), for comparison; ``overrides`` are more console
    config fields (e.g. ``loop_nice``). ``load_nice``: the load process runs at this
    niceness (e.g. 10: its clients stand for other machines, and their own CPU time
    then does not compete with the console's)."""
    from server.app import ServerThread, create_app
    from server.auth.service import Auth
    from server.bench.console import bench_backend
    from server.db.engine import sqlite_url

    for name, value in (("trials", trials), ("idle_trials", idle_trials)):
        if value < 0:
            raise ValueError(f"{name} must be >= 0, got {value}")
    for name, secs in (("hold_s", hold_s), ("heartbeat_s", heartbeat_s)):
        if not secs > 0:
            raise ValueError(f"{name} must be positive, got {secs}")
    load_before = os.getloadavg()
    console = bench_backend(
        rate_hz=rate_hz, model=model, checkpoints=checkpoints, in_process=in_process, **overrides
    )
    tmp = tempfile.TemporaryDirectory(prefix="grasp-bench-")
    auth = Auth.open(sqlite_url(Path(tmp.name) / "bench.db"))
    pw_obs, pw_op, pw_cl = (secrets.token_urlsafe(16) for _ in range(3))
    auth.users.add("bench-observer", pw_obs, "observer")
    auth.users.add("bench-operator", pw_op, "operator")
    auth.users.add("bench-clinician", pw_cl, "observer")
    obs_token, _ = auth.login("bench-observer", pw_obs)
    op_token, _ = auth.login("bench-operator", pw_op)
    server = ServerThread(create_app(console, auth=auth), host="127.0.0.1", port=0)
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(
        target=_load_main,
        args=(server.url, obs_token, flooders, observers, ready, stop, out, load_nice),
        name="grasp-bench-load",
        daemon=True,
    )

    def params(n: int) -> dict[str, Any]:
        return {
            "base": server.url,
            "token": op_token,
            "username": "bench-clinician",
            "password": pw_cl,
            "trials": n,
            "hold_s": hold_s,
            "heartbeat_s": heartbeat_s,
            "login_every_s": login_every_s,
            "timeout_s": console.config.heartbeat_timeout_s,
        }

    period = 1.0 / rate_hz
    try:
        console.start()
        server.start()
        time.sleep(1.0)  # past the first ticks
        bound = console.config.heartbeat_timeout_s + period
        idle = _phase(ctx, console, params(idle_trials), idle_seconds, bound)
        proc.start()
        if not ready.wait(60):
            raise RuntimeError("the load process did not start within 60 s")
        s0 = _latest_tick(console)
        loaded = _phase(ctx, console, params(trials), seconds, bound)
        s1 = _latest_tick(console)
        stop.set()
        load = out.get(timeout=60)
        proc.join(30)
        model_name = console.health().model
    finally:
        stop.set()
        if proc.is_alive():
            proc.terminate()
        server.stop()
        console.stop()
        auth.close()
        tmp.cleanup()
    wall = s1[0] - s0[0]
    return {
        "target_rate_hz": rate_hz,
        "cpus": os.cpu_count(),
        "load_average_before": list(load_before),
        "flooders": flooders,
        "observers": observers,
        "recognizer": model_name,
        "loop": "thread of the web process" if in_process else "own process",
        "loop_nice": console.config.loop_nice,
        "load_nice": load_nice,
        "heartbeat_timeout_s": console.config.heartbeat_timeout_s,
        "heartbeat_s": heartbeat_s,
        "hold_s": hold_s,
        "deadman_bound_s": bound,
        "idle": idle,
        "load": loaded,
        "loop_rate_ratio": loaded["loop_rate_hz"] / idle["loop_rate_hz"],
        "logins_per_s": sum(load["login_statuses"].values()) / wall,
        "login_statuses": load["login_statuses"],
        "observer_rate_hz": load["telemetry_messages"] / max(observers, 1) / wall,
        "load_errors": load["errors"][:10],
    }


def _ms(x: float) -> str:
    return "-" if math.isnan(x) else f"{1e3 * x:.0f}"


def _phase_lines(name: str, p: dict[str, Any], bound_s: float) -> list[str]:
    d, lg, rtt = p["deadman"], p["logins"], p["heartbeat_rtt_s"]
    lines = [
        f"{name}: loop {p['loop_rate_hz']:.2f} Hz, {p['loop_overruns']} overruns in "
        f"{p['loop_cycles']} cycles ({p['seconds']:.1f} s)",
    ]
    if d["trials"]:
        lines.append(
            f"  deadman stop (last input → wrist stopped), {d['trials']} trials: "
            f"p50 {_ms(d['p50_s'])} ms, p95 {_ms(d['p95_s'])} ms, max {_ms(d['max_s'])} ms; "
            f"{d['over_bound']} over the bound of {_ms(bound_s)} ms, "
            f"{d['early_releases']} live keys released early"
        )
    if rtt is not None:
        lines.append(
            f"  heartbeat → ack: p50 {_ms(rtt['p50'])} ms, p95 {_ms(rtt['p95'])} ms, "
            f"max {_ms(rtt['max'])} ms"
        )
    if lg["tries"]:
        lines.append(
            f"  legitimate logins from {CLINICIAN_ADDRESS}: {lg['ok']} of {lg['tries']} "
            f"succeeded ({100 * lg['success_rate']:.0f} %), p95 {_ms(lg['p95_s'])} ms"
        )
    if p["refused"]:
        lines.append(f"  refused control messages: {p['refused']}")
    return lines


def format_report(r: dict[str, Any]) -> str:
    rec = r["recognizer"] or "none (no shipped model installed: loop without inference)"
    statuses = ", ".join(f"{k}: {v}" for k, v in sorted(r["login_statuses"].items()))
    la = ", ".join(f"{x:.1f}" for x in r["load_average_before"])
    bound = r["deadman_bound_s"]
    return "\n".join(
        [
            f"load benchmark: sim devices, recognizer {rec}, loop ({r['loop']}) target "
            f"{r['target_rate_hz']:g} Hz; {r['cpus']} CPUs, load average before {la}",
            f"deadman: heartbeat every {_ms(r['heartbeat_s'])} ms for {_ms(r['hold_s'])} ms, "
            f"then silent; bound {_ms(bound)} ms (timeout "
            f"{_ms(r['heartbeat_timeout_s'])} ms + one cycle)",
            *_phase_lines("idle", r["idle"], bound),
            f"load: {r['flooders']} login-flood clients ({r['logins_per_s']:.0f} logins/s; "
            f"{statuses}), {r['observers']} telemetry observers "
            f"({r['observer_rate_hz']:.1f} msg/s each); loop process niceness "
            f"{r['loop_nice']:+d}, load process {r['load_nice']:+d}",
            *_phase_lines("under load", r["load"], bound),
            f"loop rate ratio (load / idle): {r['loop_rate_ratio']:.3f}",
            *([f"load process errors: {r['load_errors']}"] if r["load_errors"] else []),
        ]
    )
