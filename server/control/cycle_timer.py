"""Times each named section of a fixed-rate cycle and keeps running statistics."""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable, Iterator


class CycleTimer:
    """Named-section timer for one loop.

    ``begin()`` starts a cycle, ``with timer.section("read"): ...`` times a section,
    ``end()`` closes the cycle and returns the section times in milliseconds (plus
    ``"total"``). A cycle whose total exceeds ``period_s`` counts as an overrun.
    Statistics cover the last ``window`` cycles. The cycle methods run on the loop's
    thread; ``stats()`` may run on any other (it reads a copy of the history).
    """

    def __init__(
        self,
        period_s: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        window: int = 300,
    ) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.period_s = float(period_s)
        self._clock = clock
        self._current: dict[str, float] = {}
        self._start: float | None = None
        self._history: deque[dict[str, float]] = deque(maxlen=window)
        self.cycles = 0
        self.overruns = 0

    def begin(self) -> None:
        self._current = {}
        self._start = self._clock()

    @contextlib.contextmanager
    def section(self, name: str) -> Iterator[None]:
        t0 = self._clock()
        try:
            yield
        finally:
            self._current[name] = self._current.get(name, 0.0) + (self._clock() - t0) * 1e3

    def end(self) -> tuple[dict[str, float], bool]:
        """Close the cycle: (section times in ms incl. ``total``, whether it overran)."""
        if self._start is None:
            raise RuntimeError("CycleTimer.end() without begin()")
        total_s = self._clock() - self._start
        self._start = None
        timings = dict(self._current)
        timings["total"] = total_s * 1e3
        self._history.append(timings)
        self.cycles += 1
        overran = total_s > self.period_s
        if overran:
            self.overruns += 1
        return timings, overran

    def stats(self) -> dict[str, dict[str, float]]:
        """Per section over the window: mean, max and p95 in ms."""
        # list() of a deque is one C call under the GIL: a copy the loop thread cannot
        # change while the statistics below iterate over it.
        history = list(self._history)
        names: list[str] = []
        for h in history:
            for n in h:
                if n not in names:
                    names.append(n)
        out: dict[str, dict[str, float]] = {}
        for n in names:
            vals = sorted(h[n] for h in history if n in h)
            p95 = vals[min(len(vals) - 1, int(0.95 * len(vals)))]
            out[n] = {"mean": sum(vals) / len(vals), "max": vals[-1], "p95": p95}
        return out
