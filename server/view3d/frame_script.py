"""The script the proxy puts at the top of Viser's page (before Viser's own).

The console shows that page in a sandboxed frame (an opaque origin, in its own
renderer process): the console page cannot reach into it, so the frame tells the page
what it needs to know with ``postMessage`` (``{graspView: state}``):

* ``started``: after the frame's load event its own thread kept a 100 ms timer on time
  for 400 ms (Viser's start-up, over a second of script with software GL, is over), or
  8 s passed; the console opens its control socket then (docs/web.md);
* ``connected`` / ``closed``: Viser's WebSocket opened or closed (as its socket worker
  reports them to Viser's page); the console reloads the frame, for a fresh ticket,
  when the socket stays closed.

And one fix-up: in an opaque origin a module worker from a ``blob:`` URL does not load
(the fetch of its script counts as cross-origin), and Viser's client builds its socket
worker that way, so it never connected. The wrapper refuses such a worker at once;
Viser's client then builds the same worker from a ``data:`` URL, which loads.
"""

from __future__ import annotations

import re

FRAME_SCRIPT = """<script>(() => {
  "use strict";
  const post = (state) => {
    try { parent.postMessage({ graspView: state }, "*"); } catch (e) { /* no parent */ }
  };
  const opaque = self.origin === "null";
  const Native = window.Worker;
  window.Worker = class extends Native {
    constructor(url, options) {
      if (opaque && String(url).startsWith("blob:")) {
        throw new DOMException("no blob: module worker in an opaque origin", "SecurityError");
      }
      super(url, options);
      this.addEventListener("message", (ev) => {
        const t = ev.data && ev.data.type;
        if (t === "connected" || t === "closed") post(t);
      });
    }
  };
  const QUIET_MS = 400, CAP_MS = 8000;
  const settle = () => {
    const loadedAt = performance.now();
    let last = loadedAt, quietSince = loadedAt;
    const tick = () => {
      const now = performance.now();
      if (now - last > 150) quietSince = now;
      last = now;
      if (now - quietSince >= QUIET_MS || now - loadedAt >= CAP_MS) { post("started"); return; }
      setTimeout(tick, 100);
    };
    setTimeout(tick, 100);
  };
  if (document.readyState === "complete") settle();
  else addEventListener("load", settle, { once: true });
})();</script>"""

_HEAD = re.compile(rb"<head(\s[^>]*)?>", re.IGNORECASE)
_DOCTYPE = re.compile(rb"^\s*<!doctype[^>]*>", re.IGNORECASE)


def with_frame_script(html: bytes) -> bytes:
    """``html`` with :data:`FRAME_SCRIPT` first in its head (or right after its doctype
    when it has no head tag), so it runs before any of the page's own scripts."""
    script = FRAME_SCRIPT.encode()
    for pattern in (_HEAD, _DOCTYPE):
        m = pattern.search(html)
        if m is not None:
            return html[: m.end()] + script + html[m.end() :]
    return script + html
