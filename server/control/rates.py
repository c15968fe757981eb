"""How fast the control loop and the camera really run, over the last few seconds, and
what runs below its configured value (the ``warnings`` of ``/api/health``)."""

from __future__ import annotations

import collections
from dataclasses import dataclass


@dataclass(frozen=True)
class RateLimits:
    """The configured rates and the fractions below which health warns."""

    rate_hz: float
    min_rate_fraction: float
    max_overrun_fraction: float
    min_camera_hz: float


class LoopRates:
    """Records each tick (time, overruns so far, frame id) on the loop thread; the
    readers run on any thread (they copy the bounded deques first)."""

    def __init__(self, limits: RateLimits, *, window_s: float = 3.0) -> None:
        self.limits = limits
        self._tick_times: collections.deque[float] = collections.deque(maxlen=91)
        # (tick time, overruns so far, frame) of the last ~window_s: the recent rates.
        self._recent: collections.deque[tuple[float, int, tuple[str, int] | None]] = (
            collections.deque(maxlen=max(2, int(window_s * limits.rate_hz) + 1))
        )

    def record(self, t: float, overruns: int, frame: tuple[str, int] | None) -> None:
        self._tick_times.append(t)
        self._recent.append((t, overruns, frame))

    def loop_hz(self) -> float:
        """Ticks per second over the last ~90 ticks (0 before two ticks)."""
        ts = list(self._tick_times)
        if len(ts) < 2 or ts[-1] <= ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def camera_hz(self) -> float | None:
        """New camera frames per second over the recent ticks (None: too few ticks)."""
        recent = list(self._recent)
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 1.0:
            return None
        frames = {f for _, _, f in recent[1:] if f is not None}
        return len(frames) / (recent[-1][0] - recent[0][0])

    def warnings(self, camera_hz: float | None) -> list[str]:
        """What runs below its configured value (empty before a second of ticks)."""
        recent = list(self._recent)
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 1.0:
            return []
        lim = self.limits
        out: list[str] = []
        rate = self.loop_hz()
        floor = lim.min_rate_fraction * lim.rate_hz
        if rate < floor:
            out.append(
                f"control loop at {rate:.1f} Hz, below {floor:.1f} Hz "
                f"({lim.min_rate_fraction:.0%} of {lim.rate_hz:g} Hz)"
            )
        ticks = len(recent) - 1
        over = (recent[-1][1] - recent[0][1]) / ticks
        if over > lim.max_overrun_fraction:
            out.append(
                f"{over:.0%} of recent ticks overran their period "
                f"(more than {lim.max_overrun_fraction:.0%})"
            )
        if camera_hz is not None and camera_hz < lim.min_camera_hz:
            out.append(f"camera at {camera_hz:.1f} frames/s, below {lim.min_camera_hz:g}")
        return out
