"""``grasp bench console``: frame-capture-to-telemetry-receipt latency under load.

The console runs on the simulated arm (MuJoCo render of the forearm camera, the shipped
recognizer when installed) behind a real uvicorn on 127.0.0.1. N observers connect to
``/ws/telemetry`` with the ``websockets`` client in this process, so the receipt time
and the frame's capture time (``frame_t``) are on the same monotonic clock. For each N
the report gives latency p50/p95/max over every message received, the per-client
message rate, and the loop's own rate and overruns during the run.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm
from websockets.asyncio.client import connect

from server.wire.protocol import ModelName

log = logging.getLogger(__name__)


async def _observe(url: str, seconds: float, n: int) -> tuple[list[float], list[int]]:
    """Connect ``n`` clients, collect (receipt − capture) latencies for ``seconds``."""
    lat: list[float] = []
    counts = [0] * n
    ready = asyncio.Event()
    connected = [0]

    async def client(i: int, stop_at: list[float]) -> None:
        async with connect(url, max_queue=None) as ws:
            await ws.recv()  # hello
            connected[0] += 1
            if connected[0] == n:
                ready.set()
            await ready.wait()
            while True:
                text = await ws.recv(decode=True)
                now = time.monotonic()
                assert isinstance(text, str)
                if now >= stop_at[0]:
                    return
                # Cheap parse of the one field needed (the full message is validated in
                # tests); json.loads of the whole message would add client CPU time.
                j = text.find('"frame_t":')
                if j < 0:
                    continue
                k = text.find(",", j)
                raw = text[j + 10 : k]
                if raw == "null":
                    continue
                lat.append(now - float(raw))
                counts[i] += 1

    stop_at = [float("inf")]
    tasks = [asyncio.create_task(client(i, stop_at)) for i in range(n)]
    await asyncio.wait_for(ready.wait(), 30)
    stop_at[0] = time.monotonic() + seconds
    await asyncio.wait_for(asyncio.gather(*tasks), seconds + 30)
    return lat, counts


def bench_backend(
    *,
    rate_hz: float,
    model: ModelName,
    checkpoints: Path | None,
    in_process: bool = True,
    **overrides: Any,
) -> Any:
    """The console backend a benchmark drives: simulated devices, no 3-D view, any free
    port; the loop in this process (``in_process``) or in its own (the default of
    ``grasp serve``). ``overrides`` are more config fields."""
    from server.runtime.assembly import build_console
    from server.settings import load_config

    fields: dict[str, Any] = {
        "devices": "sim",
        "viser": False,
        "rate_hz": rate_hz,
        "model": model,
        "port": 0,
        **overrides,
    }
    if checkpoints is not None:
        fields["checkpoints"] = checkpoints
    config = load_config(None, fields)
    if in_process:
        return build_console(config, require_model=False)
    from server.runtime.loop_process import build_loop_process

    return build_loop_process(config, require_model=False)


def _loop_counts(console: Any) -> tuple[int, int]:
    """(cycles, overruns) so far: from the loop itself, or from the loop process's last
    health report (every few ticks)."""
    loop = getattr(console, "loop", None)
    if loop is not None:
        st = loop.stats()
        return int(st["cycles"]), int(st["overruns"])
    h = console.health()
    return int(h.ticks), int(h.overruns)


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) * 1e3 if xs else float("nan")


def run_console_bench(
    *,
    seconds: float = 10.0,
    observers: list[int] | None = None,
    rate_hz: float = 30.0,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
    record: bool = False,
    reach: bool = False,
    in_process: bool = True,
) -> dict[str, Any]:
    """Run the benchmark; returns the report as a dict (see the module docstring).
    ``record``: with the console recording to an MCAP file (docs/recording.md) in a
    temporary folder; the report then has the file's size and bytes per second.
    ``reach``: the simulated user keeps reaching (a scripted run) while measuring.
    ``in_process`` False: the loop in its own process, as ``grasp serve`` runs it."""
    from server.app import ServerThread, create_app
    from server.auth.service import Auth
    from server.db.engine import sqlite_url

    observers = observers or [1, 10]
    console = bench_backend(
        rate_hz=rate_hz, model=model, checkpoints=checkpoints, in_process=in_process
    )
    # Observers log in like remote ones do: a throwaway database with one observer.
    tmp = tempfile.TemporaryDirectory(prefix="grasp-bench-")
    auth = Auth.open(sqlite_url(Path(tmp.name) / "bench.db"))
    password = secrets.token_urlsafe(16)
    auth.users.add("bench-observer", password, "observer")
    token, _ = auth.login("bench-observer", password)
    server = ServerThread(create_app(console, auth=auth), host="127.0.0.1", port=0)
    recording: Any = None
    if record:
        from server.recording.setup import build_recording

        rec_config = console.config.model_copy(update={"recordings_dir": Path(tmp.name) / "rec"})
        recording = build_recording(console, rec_config, auth=auth)
    runs: list[dict[str, Any]] = []
    rec_report: dict[str, Any] | None = None
    try:
        console.start()
        if recording is not None:
            recording.start_free_run()
        if reach:
            from server.wire.protocol import MAX_RUN_LENGTH, ScriptedRun

            ack = console.control(
                ScriptedRun(type="scripted_run", count=MAX_RUN_LENGTH, seed=0), source=""
            )
            if not ack.ok:
                raise RuntimeError(f"scripted run refused: {ack.error}")
        server.start()
        url = server.url.replace("http://", "ws://") + f"/ws/telemetry?access_token={token}"
        for n in tqdm(observers, desc="bench console", unit="run"):
            c0, o0 = _loop_counts(console)
            t0 = time.monotonic()
            lat, counts = asyncio.run(_observe(url, seconds, n))
            wall = time.monotonic() - t0
            c1, o1 = _loop_counts(console)
            cycles = c1 - c0
            runs.append(
                {
                    "observers": n,
                    "messages": len(lat),
                    "latency_ms_p50": _pct(lat, 50),
                    "latency_ms_p95": _pct(lat, 95),
                    "latency_ms_max": _pct(lat, 100),
                    "client_rate_hz_min": min(counts) / seconds,
                    "client_rate_hz_mean": sum(counts) / n / seconds,
                    "loop_rate_hz": cycles / wall,
                    "loop_overruns": o1 - o0,
                    "loop_cycles": cycles,
                }
            )
        if recording is not None:
            st = recording.stop()
            if st is not None:
                rec_report = {
                    "bytes": st.bytes,
                    "seconds": st.seconds,
                    "bytes_per_s": st.bytes / st.seconds if st.seconds > 0 else None,
                    "messages": st.total(),
                    "dropped": st.dropped,
                    "tick_gaps": st.tick_gaps,
                    "camera_format": console.config.record_camera,
                }
    finally:
        server.stop()
        if recording is not None:
            recording.close()
        console.stop()
        auth.close()
        tmp.cleanup()
    return {
        "target_rate_hz": rate_hz,
        "seconds_per_run": seconds,
        "recognizer": _model_of(console),
        "loop": "in process" if in_process else "own process",
        "devices": "sim",
        "runs": runs,
        "reaching": reach,
        "recording": rec_report,
    }


def _model_of(console: Any) -> str | None:
    rec = getattr(console, "recognizer", None)
    if rec is not None:
        return str(rec.model_name)
    return getattr(console, "model", None)


def format_report(report: dict[str, Any]) -> str:
    rec = report["recognizer"] or "none (no shipped model installed: loop without inference)"
    lines = [
        f"console benchmark: sim devices, recognizer {rec}, loop target "
        f"{report['target_rate_hz']:g} Hz, {report['seconds_per_run']:g} s per run"
        + (f", loop {report['loop']}" if "loop" in report else "")
        + (", arm reaching" if report.get("reaching") else "")
        + (", recording" if report.get("recording") else ""),
        f"{'observers':>9} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8} {'client Hz':>10} "
        f"{'loop Hz':>8} {'overruns':>8}",
    ]
    for r in report["runs"]:
        lines.append(
            f"{r['observers']:>9} {r['latency_ms_p50']:>8.1f} {r['latency_ms_p95']:>8.1f} "
            f"{r['latency_ms_max']:>8.1f} {r['client_rate_hz_min']:>10.1f} "
            f"{r['loop_rate_hz']:>8.1f} {r['loop_overruns']:>8d}"
        )
    lines.append("latency: frame capture → telemetry received by a WebSocket client")
    r = report.get("recording")
    if r is not None:
        lines.append(
            f"recording: {r['bytes']} bytes in {r['seconds']:.1f} s = "
            f"{r['bytes_per_s'] / 1e3:.1f} kB/s ({r['camera_format']} frames), "
            f"{r['messages']} messages, {r['dropped']} dropped, {r['tick_gaps']} ticks missed"
        )
    return "\n".join(lines)
