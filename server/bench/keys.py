"""``grasp bench keys``: keydown in the browser → servo command, end to end.

The console runs on the simulated arm (shipped recognizer when installed) in manual mode
behind a real uvicorn on 127.0.0.1 and serves the built web client (``web/dist``). A
headless Chromium (Playwright) opens the console page logged in as an operator; each
trial presses → or ← (alternately) and measures, on the machine's monotonic clock, the
time from the moment the key press is handed to the browser to the first servo command
that turns the wrist: the tick whose command changed, at the moment its "send" section
began (tick start + read + infer + control times). The control loop runs in its own
process as in the product (``--in-process``: a thread of the web process). The path is
the whole one an operator's key takes: browser event → page → control worker →
WebSocket → server → loop process → next tick → servo bus.
"""

from __future__ import annotations

import logging
import secrets
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from server.wire.protocol import ModelName

log = logging.getLogger(__name__)

CHROMIUM = Path("/usr/bin/chromium")


def run_keys_bench(
    *,
    trials: int = 20,
    rate_hz: float = 30.0,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
    chromium: Path = CHROMIUM,
    in_process: bool = False,
) -> dict[str, Any]:
    from server.app import ServerThread, create_app
    from server.auth.deps import COOKIE
    from server.auth.service import Auth
    from server.bench.console import bench_backend
    from server.db.engine import sqlite_url
    from server.settings import DEFAULT_WEB_DIST

    if not (DEFAULT_WEB_DIST / "index.html").is_file():
        raise UserError(f"no built web client in {DEFAULT_WEB_DIST}: run `make web` first")
    if not chromium.is_file():
        raise UserError(f"{chromium} is missing: install Debian's chromium package")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise UserError("grasp bench keys needs playwright (pip install the dev extras)") from None
    console = bench_backend(
        rate_hz=rate_hz, model=model, checkpoints=checkpoints, in_process=in_process, mode="manual"
    )
    moved = threading.Event()
    state: dict[str, Any] = {"last": None, "armed": False, "at": 0.0, "t0": 0.0}

    def on_tick(snap: Any) -> None:
        tick = snap.tick
        deg = tick.command.wrist_deg
        last = state["last"]
        if state["armed"] and last is not None and deg != last and tick.t >= state["t0"] - 0.1:
            ms = sum(tick.timings_ms.get(k, 0.0) for k in ("read", "infer", "control"))
            state["armed"] = False
            state["at"] = tick.t + ms / 1e3
            moved.set()
        state["last"] = deg

    console.tick_listeners.append(on_tick)
    tmp = tempfile.TemporaryDirectory(prefix="grasp-bench-")
    auth = Auth.open(sqlite_url(Path(tmp.name) / "bench.db"))
    password = secrets.token_urlsafe(16)
    auth.users.add("bench-operator", password, "operator")
    token, _ = auth.login("bench-operator", password)
    server = ServerThread(
        create_app(console, auth=auth, web_dist=DEFAULT_WEB_DIST), host="127.0.0.1", port=0
    )
    lat: list[float] = []
    try:
        console.start()
        server.start()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=str(chromium),
                headless=True,
                args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
            )
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.context.add_cookies([{"name": COOKIE, "value": token, "url": server.url}])
            page.goto(server.url + "/")
            page.wait_for_selector("[data-testid=conn-control][data-state=open]", timeout=30000)
            page.wait_for_selector("[data-testid=conn-telemetry][data-state=open]", timeout=30000)
            for i in range(trials):
                key = "ArrowRight" if i % 2 == 0 else "ArrowLeft"
                moved.clear()
                t0 = time.monotonic()
                state["t0"] = t0
                state["armed"] = True
                page.keyboard.down(key)
                if not moved.wait(5.0):
                    raise RuntimeError(f"trial {i}: no servo command within 5 s of {key}")
                lat.append(state["at"] - t0)
                page.wait_for_timeout(300)  # hold briefly, like an operator
                page.keyboard.up(key)
                page.wait_for_timeout(400)
            browser.close()
    finally:
        server.stop()
        console.stop()
        auth.close()
        tmp.cleanup()
    ms = np.asarray(lat) * 1e3
    return {
        "trials": trials,
        "target_rate_hz": rate_hz,
        "recognizer": console.health().model,
        "loop": "thread of the web process" if in_process else "own process",
        "latency_ms": [float(x) for x in ms],
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
    }


def format_report(r: dict[str, Any]) -> str:
    rec = r["recognizer"] or "none (loop without inference)"
    return (
        f"keydown → servo command: {r['trials']} key presses in headless Chromium, loop "
        f"({r['loop']}) {r['target_rate_hz']:g} Hz, recognizer {rec}\n"
        f"p50 {r['p50_ms']:.1f} ms, p95 {r['p95_ms']:.1f} ms, max {r['max_ms']:.1f} ms"
    )
