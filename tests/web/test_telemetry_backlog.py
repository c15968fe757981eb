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
    # Messages queued in the browser during the block are consecutive ticks; the first
    # one sent after the page answered again is the newest and jumps ahead.
    jump = next((i for i in range(1, len(after)) if after[i] - after[i - 1] > 1), None)
    assert jump is not None, f"no jump to the newest tick after the block: {after}"
    stale = jump  # after[0 .. jump-1] waited in the browser while it was blocked
    assert stale <= 2, f"{stale} stale messages were queued in the browser: {after}"
    # ... skipping what was published meanwhile (at least half of it: the loop's own
    # rate under load sets how much that is, 45 ticks at 30 Hz on a quiet machine).
    assert after[jump] - before[-1] > during // 2, (during, before[-3:], after[:6])


def _published(console: Any) -> int:
    """The telemetry hub's sequence number: how many ticks it has published."""
    got = console.hub.latest()
    return 0 if got is None else int(got[0])
