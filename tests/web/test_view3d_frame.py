"""The 3-D view runs off the console page's main thread, and still shows the scene.

The console shows Viser's page in a sandboxed frame (an opaque origin), which Chromium
runs in a renderer process of its own: Viser's software-GL frames then no longer run
on the thread that handles the operator's keys and telemetry. Here a real Viser (the
console's own ``ViserView``) runs behind the proxy; the checks are of where the frame
runs and what it reached, not of durations."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.runtime.console import Console
from server.view3d.viser_view import ViserView
from tests.server.auth.helpers import browser_login
from tests.web.test_console_page import TIMEOUT_MS, _served, tid

#: How long a view that lost its socket may take to be loaded and connected again.
RECONNECT_MS = 3 * TIMEOUT_MS

pytestmark = pytest.mark.e2e


def _real_view(console: Console) -> ViserView:
    return ViserView(console.hub, host="127.0.0.1", port=0, rate_hz=10.0)


def _on_connect(view: ViserView) -> threading.Event:
    """Set each time a client connects to the view (clear it to wait for the next)."""
    connected = threading.Event()
    view.server.on_client_connect(lambda client: connected.set())
    return connected


@contextlib.contextmanager
def _console_with_view(
    web_dist: Path, tmp_path: Path, page: Any, monkeypatch: pytest.MonkeyPatch
) -> Iterator[tuple[Any, threading.Event, Any]]:
    """The console with a real Viser behind its proxy, open in ``page`` once the view's
    client has connected its WebSocket from the sandboxed frame (the frame says so, and
    viser has the client): (served console, the connect event, the frame element)."""
    from playwright.sync_api import expect
    from viser import _client_autobuild

    monkeypatch.setattr(_client_autobuild, "ensure_client_is_built", lambda: None)
    with _served(web_dist, tmp_path, view=_real_view) as s:
        connected = _on_connect(s.viser)
        browser_login(page, s.url, s.token)
        page.goto(s.url + "/")
        frame_el = tid(page, "viser-frame")
        expect(frame_el).to_have_attribute("data-socket", "open", timeout=TIMEOUT_MS)
        assert connected.wait(TIMEOUT_MS / 1000)
        yield s, connected, frame_el


def _view_frame(page: Any) -> Any:
    frames = [f for f in page.frames if "/viser/t/" in f.url]
    assert len(frames) == 1, [f.url for f in page.frames]
    return frames[0]


def test_the_3d_view_runs_in_its_own_process_and_shows_the_scene(
    web_dist: Path, tmp_path: Path, page: Any, artifacts: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from playwright.sync_api import expect

    with _console_with_view(web_dist, tmp_path, page, monkeypatch) as (s, _, frame_el):
        # Viser's client connected (above), started and drew its canvas.
        expect(frame_el).to_have_attribute("data-started", "true", timeout=TIMEOUT_MS)
        canvas = page.frame_locator("[data-testid=viser-frame]").locator("canvas").first
        expect(canvas).to_be_visible(timeout=TIMEOUT_MS)
        assert s.viser.updates > 0  # the view is sending the arm's state to it
        # The frame is an opaque origin, loaded from its ticket URL, and the page
        # cannot reach into it.
        frame = _view_frame(page)
        assert frame.evaluate("() => self.origin") == "null"
        assert frame.url.startswith(s.url + "/viser/t/")
        assert page.evaluate(
            "() => { try { return document.querySelector('[data-testid=viser-frame]')"
            ".contentDocument === null; } catch (e) { return true; } }"
        )
        # Chromium runs it out of process: a target of its own, beside the page's.
        cdp = page.context.browser.new_browser_cdp_session()
        try:
            targets = cdp.send("Target.getTargets")["targetInfos"]
        finally:
            cdp.detach()
        own = [t for t in targets if t["type"] == "iframe" and "/viser/t/" in t["url"]]
        assert len(own) == 1, [(t["type"], t["url"][:60]) for t in targets]
        page.screenshot(path=str(artifacts / "console-3d-view-sandboxed.png"))


def test_a_closed_view_socket_gets_a_fresh_ticket(
    web_dist: Path, tmp_path: Path, page: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Viser's client retries only while its frame has the focus, and a ticket opens
    one socket: when the view's socket closes, the page loads the frame again with a
    new ticket and the view connects again."""
    from playwright.sync_api import expect

    with _console_with_view(web_dist, tmp_path, page, monkeypatch) as (s, connected, frame_el):
        connected.clear()
        first = _view_frame(page).url
        # The view drops its connections (as it does when it restarts). Viser tells of a
        # client before it lists the connection that disconnect_all_clients() closes; on
        # a busy machine the first call can come before that, so it is repeated until the
        # frame says its socket closed.
        deadline = time.monotonic() + RECONNECT_MS / 1000
        while True:
            s.viser.server._websock_server.disconnect_all_clients()
            try:
                expect(frame_el).to_have_attribute("data-socket", "closed", timeout=1000)
                break
            except AssertionError:
                if time.monotonic() > deadline:
                    raise
        # A bound, not a latency: the page waits 2 s, then the frame loads and Viser's
        # client starts again (over a second of script on software GL, far more on a busy
        # machine: a full test run on 2 cores once took longer than TIMEOUT_MS).
        expect(frame_el).to_have_attribute("data-socket", "open", timeout=RECONNECT_MS)
        assert _view_frame(page).url != first  # loaded again, with a new ticket
        assert connected.wait(RECONNECT_MS / 1000)
