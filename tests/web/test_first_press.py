"""The first arrow press after the page is ready reaches the server like later ones.

Viser starts with over a second of script after its frame has loaded, on a machine
without GPU rendering. Its frame is sandboxed and runs in a renderer process of its own,
but on a 2-core machine its start-up still competes with the page for the CPU, and
before the frame was sandboxed a key pressed then waited for it on the page's thread.
The page opens its control socket (and says "control: open") only once the 3-D view
says it has started: the script the proxy puts at the top of the view's page posts
``started`` once the frame's own thread runs on time after its load. Here a stand-in
view blocks its thread after its load, as Viser's start-up does; the test checks the
order of events in a real Chromium (no durations)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.server.auth.helpers import browser_login
from tests.web import test_console_page
from tests.web.stand_ins import StubViser
from tests.web.test_console_page import TIMEOUT_MS, _served, tid

pytestmark = pytest.mark.e2e

#: A 3-D view that, like Viser, keeps the main thread busy for a while after its load.
SLOW_START = (
    b"<!doctype html><title>3-D view</title><body>scene<script>"
    b"addEventListener('load', () => setTimeout(() => {"
    b"  const end = performance.now() + 1200; while (performance.now() < end) {}"
    b"  parent.postMessage({ test: 'view started' }, '*');"
    b"}, 20));"
    b"</script></body>"
)

#: Records, in the console page, when the control indicator first said "open".
ORDER = """
window.__order = [];
addEventListener('message', (ev) => {
  if (ev.data && ev.data.test) window.__order.push(ev.data.test);
});
new MutationObserver(() => {
  const el = document.querySelector('[data-testid=conn-control]');
  if (el && el.dataset.state === 'open' && !window.__order.includes('control open')) {
    window.__order.push('control open');
  }
}).observe(document, { attributes: true, subtree: true, attributeFilter: ['data-state'] });
"""


def test_control_opens_only_after_the_3d_view_has_started(
    web_dist: Path, tmp_path: Path, page: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from playwright.sync_api import expect

    monkeypatch.setattr(test_console_page, "StubViser", lambda: StubViser(page=SLOW_START))
    with _served(web_dist, tmp_path) as s:
        browser_login(page, s.url, s.token)
        page.add_init_script(ORDER)
        page.goto(s.url + "/")
        control = tid(page, "conn-control")
        expect(control).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
        order = page.evaluate("() => window.__order")
        assert order == ["view started", "control open"], order
        assert tid(page, "viser-frame").get_attribute("data-started") == "true"
        # And the first press then reaches the server.
        page.keyboard.down("ArrowRight")
        page.wait_for_function(
            "() => document.querySelector('[data-testid=held-keys]').dataset.held === 'right'",
            timeout=TIMEOUT_MS,
        )
        page.keyboard.up("ArrowRight")
    assert "keydown" in s.control_log
