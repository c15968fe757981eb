"""``grasp bench keys``: keydown in the browser → servo command, and → the page's telemetry.

The console runs on the simulated arm (shipped recognizer when installed) in manual mode
behind a real uvicorn on 127.0.0.1 and serves the built web client (``web/dist``). A
headless Chromium (Playwright, software rendering) opens the console page logged in as
an operator; each trial presses → or ← (toward the far end of the wrist's range, so
that it moves) and measures, from the moment the key press is handed to the browser:

* **servo**: the first servo command that turns the wrist: the tick whose command
  changed, at the moment its "send" section began (tick start + read + infer + control
  times), on the machine's monotonic clock;
* **page**: the first telemetry message the page receives of that tick or a later one
  (the first that shows the manual command), on the wall clock the browser and this
  process share (a probe added to the page's telemetry socket records each message's
  tick and arrival; the console's own code is unchanged).

The control loop runs in its own process as in the product (``--in-process``: a thread
of the web process). The path is the whole one an operator's key takes: browser event →
page → control worker → WebSocket → server → loop process → next tick → servo bus, and
back over ``/ws/telemetry`` to the page.

``view_hidden`` runs it with the view hidden in the page (as its Hide button leaves it).
``view3d`` runs the console with its 3-D view (Viser, behind ``/viser/``), waits until
the page's embedded view has drawn, and checks it is on screen. ``hogs`` starts that many
CPU-burning processes for the run. ``holds`` holds an arrow key for ``hold_s`` seconds
that many times (the wrist starts at one end of its range) and reports the angle moved
against ``manual_rate_deg_s`` × ``hold_s`` and every key the server's heartbeat fail-safe
released while it was still held (the page re-asserts such a key and counts it).
The first press is made as soon as the page says its sockets are open, before the 3-D
view has loaded, and is reported apart (``first_*``).
"""

from __future__ import annotations

import logging
import os
import secrets
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from server.bench.hogs import cpu_hogs
from server.bench.proc_cpu import CpuMeter, browser_groups
from server.wire.protocol import ModelName

log = logging.getLogger(__name__)

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]

#: Added to the console page before its scripts run: records, for the page's telemetry
#: socket, when each telemetry message arrived (wall clock, ms) with its seq and tick.
PAGE_PROBE = """
(() => {
  if (window.top !== window) return;
  const Native = window.WebSocket;
  const probe = { last: null, times: [], seqs: [], ticks: [] };
  window.__keysProbe = probe;
  class Probed extends Native {
    constructor(url, protocols) {
      super(url, protocols);
      if (!String(url).includes("/ws/telemetry")) return;
      this.addEventListener("message", (ev) => {
        if (typeof ev.data !== "string") return;
        let m;
        try { m = JSON.parse(ev.data); } catch (e) { return; }
        if (m.type !== "telemetry") return;
        const now = performance.timeOrigin + performance.now();
        probe.times.push(now);
        probe.seqs.push(m.seq);
        probe.ticks.push(m.tick);
        probe.last = m.wrist.commanded_deg;
      });
    }
  }
  window.WebSocket = Probed;
})();
"""

#: Added before the console page's scripts with ``view_hidden``: the page's 3-D view is
#: hidden as the operator's Hide button leaves it (web/src/main.ts, VIEW_HIDDEN_KEY).
HIDE_VIEW = "try { localStorage.setItem('grasp.view3d.hidden', 'true'); } catch (e) {}"

#: How often the bench's page-side waits look (ms).
POLL_MS = 10

#: The arrival time of the first telemetry message of tick ``t`` or later (null: none yet).
_ARRIVED = (
    "(t) => { const p = window.__keysProbe; const i = p.ticks.findIndex((k) => k >= t);"
    " return i < 0 ? null : p.times[i]; }"
)
_REASSERTED = (
    "() => Number(document.querySelector('[data-testid=held-keys]').dataset.reasserted || '0')"
)


def _view_pixel_ratio(page: Any) -> float | None:
    """Canvas pixels per CSS pixel of the 3-D view's frame (None: no canvas found)."""
    for frame in page.frames:
        if "/viser/" not in frame.url:
            continue
        got = frame.evaluate(  # the scene's canvas: the largest drawn one (Viser
            # overlays an empty 2-D canvas of the same size)
            "() => { const cs = [...document.querySelectorAll('canvas')]"
            ".filter((c) => c.clientWidth > 0 && c.width > 0)"
            ".sort((a, b) => b.clientWidth * b.clientHeight - a.clientWidth * a.clientHeight);"
            " return cs.length ? cs[0].width / cs[0].clientWidth : null; }"
        )
        if got is not None:
            return float(got)
    return None


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(xs), q)) if xs else None


def _max_in_window(times_ms: list[float], window_ms: float) -> int:
    """Most messages that arrived within any ``window_ms`` span."""
    t = np.sort(np.asarray(times_ms))
    if t.size == 0:
        return 0
    ends = np.searchsorted(t, t + window_ms, side="left")
    return int((ends - np.arange(t.size)).max())


def run_keys_bench(
    *,
    trials: int = 20,
    rate_hz: float = 30.0,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
    chromium: Path = CHROMIUM,
    in_process: bool = False,
    view3d: bool = False,
    view_hidden: bool = False,
    hogs: int = 0,
    holds: int = 0,
    hold_s: float = 2.0,
) -> dict[str, Any]:
    from server.app import ServerThread, create_app
    from server.auth.deps import COOKIE
    from server.auth.service import Auth
    from server.bench.console import bench_backend
    from server.control.wrist import WRIST_MAX_DEG, WRIST_MIN_DEG
    from server.db.engine import sqlite_url
    from server.settings import DEFAULT_WEB_DIST

    if trials < 1:
        raise UserError(f"trials must be at least 1, got {trials}")
    if view_hidden and not view3d:
        raise UserError("view_hidden needs view3d (grasp bench keys --view3d --view-hidden)")
    if hogs < 0 or holds < 0:
        raise UserError(f"hogs and holds must be 0 or more, got {hogs} and {holds}")
    if not hold_s > 0:
        raise UserError(f"hold_s must be positive, got {hold_s}")
    if not (DEFAULT_WEB_DIST / "index.html").is_file():
        raise UserError(f"no built web client in {DEFAULT_WEB_DIST}: run `make web` first")
    if not chromium.is_file():
        raise UserError(f"{chromium} is missing: install Debian's chromium package")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise UserError("grasp bench keys needs playwright (pip install the dev extras)") from None
    extra: dict[str, Any] = {"viser": True, "viser_port": 0} if view3d else {}
    console = bench_backend(
        rate_hz=rate_hz,
        model=model,
        checkpoints=checkpoints,
        in_process=in_process,
        mode="manual",
        **extra,
    )
    speed = float(console.config.manual_rate_deg_s)
    moved = threading.Event()
    state: dict[str, Any] = {
        "last": None,
        "armed": False,
        "at": 0.0,
        "t0": 0.0,
        "deg": None,
        "tick": 0,
    }

    def on_tick(snap: Any) -> None:
        tick = snap.tick
        deg = tick.command.wrist_deg
        last = state["last"]
        if state["armed"] and last is not None and deg != last and tick.t >= state["t0"] - 0.1:
            ms = sum(tick.timings_ms.get(k, 0.0) for k in ("read", "infer", "control"))
            state["armed"] = False
            state["at"] = tick.t + ms / 1e3
            state["tick"] = int(tick.index)
            moved.set()
        state["last"] = deg
        state["deg"] = float(deg)

    console.tick_listeners.append(on_tick)
    tmp = tempfile.TemporaryDirectory(prefix="grasp-bench-")
    auth = Auth.open(sqlite_url(Path(tmp.name) / "bench.db"))
    password = secrets.token_urlsafe(16)
    auth.users.add("bench-operator", password, "operator")
    token, _ = auth.login("bench-operator", password)
    server = ServerThread(
        create_app(console, auth=auth, web_dist=DEFAULT_WEB_DIST), host="127.0.0.1", port=0
    )
    servo: list[float] = []
    page_ms: list[float] = []
    first: dict[str, float] = {}
    hold_rows: list[dict[str, float]] = []
    view_visible: float | None = None  # the share of the 3-D view's frame on screen
    view_dpr: float | None = None  # the 3-D view's canvas pixels per CSS pixel

    def loop_pids() -> list[int]:  # the loop's process exists once the console started
        pid = getattr(console, "loop_pid", None)
        return [] if pid is None else [int(pid)]

    meter = CpuMeter({**browser_groups(), "loop": loop_pids, "web": lambda: [os.getpid()]})
    cpu: dict[str, float] = {}
    rates: dict[str, int] = {}
    load0 = os.getloadavg()[0]
    wall0 = time.monotonic()

    def press(page: Any, key: str, i: int) -> tuple[float, float]:
        """Key down; (ms to the servo command, ms until the page received the telemetry
        of the tick that sent it, or a later one)."""
        moved.clear()
        t0 = time.monotonic()
        w0 = time.time()
        state["t0"] = t0
        state["armed"] = True
        page.keyboard.down(key)
        if not moved.wait(5.0):
            raise RuntimeError(f"press {i}: no servo command within 5 s of {key}")
        # Polled on a timer: the default, on animation frames, stops while the page draws
        # no frames (its compositor waits for the GPU process, busy with the 3-D view).
        page.wait_for_function(
            f"() => ({_ARRIVED})({state['tick']}) !== null", timeout=5000, polling=POLL_MS
        )
        hit = float(page.evaluate(_ARRIVED, state["tick"]))
        return (state["at"] - t0) * 1e3, hit - w0 * 1e3

    def settle(page: Any, ms: float) -> None:
        page.wait_for_timeout(ms)

    try:
        with cpu_hogs(hogs):
            console.start()
            server.start()
            with sync_playwright() as pw:
                browser = pw.chromium.launch(
                    executable_path=str(chromium), headless=True, args=CHROMIUM_ARGS
                )
                page = browser.new_page(viewport={"width": 1280, "height": 720})
                page.add_init_script(PAGE_PROBE)
                if view_hidden:  # as if the operator had pressed Hide before
                    page.add_init_script(HIDE_VIEW)
                page.context.add_cookies([{"name": COOKIE, "value": token, "url": server.url}])
                page.goto(server.url + "/")
                page.wait_for_selector("[data-testid=conn-control][data-state=open]", timeout=30000)
                page.wait_for_selector(
                    "[data-testid=conn-telemetry][data-state=open]", timeout=30000
                )
                page.wait_for_function(
                    "() => window.__keysProbe.last !== null", timeout=30000, polling=POLL_MS
                )
                # The first press, as soon as the page is ready (the 3-D view still loading).
                s, p = press(page, "ArrowRight", 0)
                first = {"servo_ms": s, "page_ms": p}
                settle(page, 300)
                page.keyboard.up("ArrowRight")
                if view3d and not view_hidden:
                    frame = page.frame_locator("[data-testid=viser-frame]")
                    frame.locator("canvas").first.wait_for(state="visible", timeout=60000)
                    settle(page, 2000)  # the scene arrives over viser's socket
                    box = page.locator("[data-testid=viser-frame]").bounding_box()
                    if box is not None and box["height"] > 0:
                        shown = min(box["y"] + box["height"], 720.0) - max(box["y"], 0.0)
                        view_visible = max(0.0, shown) / box["height"]
                    view_dpr = _view_pixel_ratio(page)
                settle(page, 400)
                t_start = time.time() * 1e3
                meter.start()
                for i in range(trials):
                    # Toward the far end of the range, so that every press moves the wrist.
                    mid = (WRIST_MIN_DEG + WRIST_MAX_DEG) / 2
                    key = "ArrowRight" if float(state["deg"] or 0.0) < mid else "ArrowLeft"
                    s, p = press(page, key, i + 1)
                    servo.append(s)
                    page_ms.append(p)
                    settle(page, 300)  # hold briefly, like an operator
                    page.keyboard.up(key)
                    settle(page, 400)
                for h in range(holds):
                    # From one end of the range: hold ← long enough to reach it.
                    page.keyboard.down("ArrowLeft")
                    settle(page, 1000 * 180.0 / speed + 500)
                    page.keyboard.up("ArrowLeft")
                    settle(page, 500)
                    before = state["deg"]
                    again0 = int(page.evaluate(_REASSERTED))
                    page.keyboard.down("ArrowRight")
                    time.sleep(hold_s)
                    page.keyboard.up("ArrowRight")
                    settle(page, 500)
                    hold_rows.append(
                        {
                            "moved_deg": abs(float(state["deg"]) - float(before)),
                            "expected_deg": min(speed * hold_s, 180.0),
                            "early_releases": int(page.evaluate(_REASSERTED)) - again0,
                        }
                    )
                    log.info("hold %d: %s", h, hold_rows[-1])
                cpu = meter.stop()
                times = [
                    float(x)
                    for x in page.evaluate("() => window.__keysProbe.times")
                    if float(x) >= t_start
                ]
                rates = {
                    "max_per_1s": _max_in_window(times, 1000.0),
                    "max_per_100ms": _max_in_window(times, 100.0),
                }
                browser.close()
    finally:
        server.stop()
        console.stop()
        auth.close()
        tmp.cleanup()
    wall = time.monotonic() - wall0
    return {
        "trials": trials,
        "target_rate_hz": rate_hz,
        "recognizer": console.health().model,
        "loop": "thread of the web process" if in_process else "own process",
        "view3d": view3d,
        "view3d_hidden": view_hidden,
        "view3d_on_screen_fraction": view_visible,
        "view3d_pixel_ratio": view_dpr,
        "cpu_cores": cpu,
        "hogs": hogs,
        "cpus": os.cpu_count(),
        "load_avg_1m": [load0, os.getloadavg()[0]],
        "wall_s": wall,
        "latency_ms": servo,
        "p50_ms": _pct(servo, 50),
        "p95_ms": _pct(servo, 95),
        "max_ms": max(servo),
        "page_latency_ms": page_ms,
        "page_p50_ms": _pct(page_ms, 50),
        "page_p95_ms": _pct(page_ms, 95),
        "page_max_ms": max(page_ms),
        "first_servo_ms": first.get("servo_ms"),
        "first_page_ms": first.get("page_ms"),
        "telemetry_in_page": rates,
        "manual_rate_deg_s": speed,
        "holds": hold_rows,
        "early_releases": sum(int(r["early_releases"]) for r in hold_rows),
    }


def format_report(r: dict[str, Any]) -> str:
    rec = r["recognizer"] or "none (loop without inference)"
    view = "no 3-D view"
    if r.get("view3d_hidden"):
        view = "3-D view running but hidden in the page (its Hide button)"
    elif r["view3d"]:
        shown = r["view3d_on_screen_fraction"]
        dpr = r.get("view3d_pixel_ratio")
        view = (
            f"3-D view on ({'?' if shown is None else f'{100 * shown:.0f} %'} of it on screen, "
            f"{'?' if dpr is None else f'{dpr:.2g}'} canvas pixels per CSS pixel)"
        )
    lines = [
        f"keydown → servo command and → page telemetry: {r['trials']} key presses in headless "
        f"Chromium (software GL), {view}, {r['hogs']} CPU hogs, loop ({r['loop']}) "
        f"{r['target_rate_hz']:g} Hz, recognizer {rec}",
        f"servo: p50 {r['p50_ms']:.1f} ms, p95 {r['p95_ms']:.1f} ms, max {r['max_ms']:.1f} ms",
        f"page:  p50 {r['page_p50_ms']:.1f} ms, p95 {r['page_p95_ms']:.1f} ms, "
        f"max {r['page_max_ms']:.1f} ms",
        f"first press after load: servo {r['first_servo_ms']:.1f} ms, "
        f"page {r['first_page_ms']:.1f} ms",
        f"telemetry in the page: at most {r['telemetry_in_page'].get('max_per_1s', 0)} "
        f"messages in 1 s, {r['telemetry_in_page'].get('max_per_100ms', 0)} in 100 ms",
    ]
    for i, h in enumerate(r["holds"]):
        lines.append(
            f"hold {i + 1}: moved {h['moved_deg']:.0f}° of {h['expected_deg']:.0f}°, "
            f"{h['early_releases']} early releases"
        )
    if r.get("cpu_cores"):
        used = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_cores"].items())
        lines.append(f"cores used during the presses and holds: {used}")
    lines.append(
        f"CPU: {r['cpus']} cores, 1-min load average {r['load_avg_1m'][0]:.1f} at the start, "
        f"{r['load_avg_1m'][1]:.1f} at the end ({r['wall_s']:.0f} s)"
    )
    return "\n".join(lines)
