"""A busy page gets no backlog of stale telemetry: in a real headless Chromium whose main
thread is blocked, the server sends at most the page's flow-control window; after the
block the page gets the newest tick, not a burst of the ones it missed (counts, no times)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from server.bench.keys import PAGE_PROBE
from tests.server.auth.helpers import browser_login
from tests.web.test_console_page import TIMEOUT_MS, _served, open_console

pytestmark = pytest.mark.e2e

#: Blocks the page's main thread (as a long rendering task would) for 1.5 s: at 30 Hz the
#: loop publishes about 45 ticks meanwhile. Returns how many telemetry messages the page
#: had handled when the block ended (none are handled during it).
BLOCK = """() => {
  const end = performance.now() + 1500;
  while (performance.now() < end) {}
  return window.__keysProbe.seqs.length;
}"""


def test_a_blocked_page_gets_the_newest_tick_not_a_backlog(
    web_dist: Path, tmp_path: Path, page: Any
) -> None:
    with _served(web_dist, tmp_path) as s:
        browser_login(page, s.url, s.token)
        page.add_init_script(PAGE_PROBE)
        open_console(page, s.url)
        page.wait_for_function("() => window.__keysProbe.seqs.length >= 10", timeout=TIMEOUT_MS)
        seq0 = _published(s.console)
        mark = int(page.evaluate(BLOCK))
        during = _published(s.console) - seq0  # ticks the loop published meanwhile
        page.wait_for_function(
            "(m) => window.__keysProbe.seqs.length >= m + 6", arg=mark, timeout=TIMEOUT_MS
        )
        seqs = [int(x) for x in page.evaluate("() => window.__keysProbe.seqs")]
    before, after = seqs[:mark], seqs[mark:]
    # The first message after the block that skips at least half of what the loop
    # published meanwhile (the loop's own rate under load sets how much that is, 45
    # ticks at 30 Hz on a quiet machine) is the newest tick, sent once the page
    # answered again; the ones before it waited in the browser during the block (sent
    # as the block began, newest-first too, so they need not be consecutive).
    fresh = next((i for i, x in enumerate(after) if x - before[-1] > during // 2), None)
    assert fresh is not None, f"no jump to the newest tick after the block: {during}, {after}"
    assert fresh <= 2, f"{fresh} stale messages were queued in the browser: {during}, {after}"


def _published(console: Any) -> int:
    """The telemetry hub's sequence number: how many ticks it has published."""
    got = console.hub.latest()
    return 0 if got is None else int(got[0])
