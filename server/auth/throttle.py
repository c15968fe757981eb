"""Login throttling: failure counters per key, and the gate that lets one password check
(Argon2) run at a time without letting one client address take every turn.

docs/security.md ("Sessions") states the limits; :class:`server.auth.service.Auth` uses
one :class:`Throttle` per (address, username) pair, one per address, and one
:class:`HashGate`.
"""

from __future__ import annotations

import collections
import contextlib
import threading
from collections.abc import Callable, Iterator

#: Throttle entries kept in memory (oldest forgotten first).
THROTTLE_KEYS = 10_000


class Throttle:
    """Failure counters for keys (an address, an address + username pair): ``failures``
    within ``window_s`` lock the key for ``lock_s``."""

    def __init__(
        self, clock: Callable[[], float], *, failures: int, window_s: float, lock_s: float
    ) -> None:
        self._clock = clock
        self.failures, self.window_s, self.lock_s = failures, window_s, lock_s
        self._lock = threading.Lock()
        self._fails: collections.OrderedDict[str, collections.deque[float]] = (
            collections.OrderedDict()
        )
        self._locked_until: dict[str, float] = {}
        self._reported: set[str] = set()

    def wait_s(self, key: str) -> tuple[float, bool]:
        """Seconds ``key`` must still wait, and whether this is the first refusal of the
        current lock (only that one is audited: a flood must not flood the audit log)."""
        with self._lock:
            wait = max(0.0, self._locked_until.get(key, 0.0) - self._clock())
            if wait <= 0:
                self._locked_until.pop(key, None)
                self._reported.discard(key)
                return 0.0, False
            first = key not in self._reported
            self._reported.add(key)
            return wait, first

    def failed(self, key: str) -> None:
        now = self._clock()
        with self._lock:
            q = self._fails.pop(key, None) or collections.deque()
            self._fails[key] = q  # most recent last
            q.append(now)
            while q and q[0] < now - self.window_s:
                q.popleft()
            if len(q) >= self.failures:
                self._locked_until[key] = now + self.lock_s
                q.clear()
            while len(self._fails) > THROTTLE_KEYS:
                old, _ = self._fails.popitem(last=False)
                if self._locked_until.get(old, 0.0) <= now:
                    self._locked_until.pop(old, None)
                    self._reported.discard(old)

    def succeeded(self, key: str) -> None:
        with self._lock:
            self._fails.pop(key, None)
            self._locked_until.pop(key, None)
            self._reported.discard(key)


class HashGate:
    """Lets one password check run at a time. At most ``queue`` callers wait for their
    turn (for up to ``wait_s``), and at most ``per_key`` of them (waiting or running)
    come from one key (a client address): a flood from one address holds one place and
    cannot fill the queue, so a login from elsewhere still gets its turn."""

    def __init__(self, queue: int, wait_s: float, *, per_key: int = 1) -> None:
        self._run = threading.Lock()
        self._count = threading.Lock()
        self._waiting = 0
        self._in_flight: collections.Counter[str] = collections.Counter()
        self.queue, self.wait_s, self.per_key = queue, wait_s, per_key

    @contextlib.contextmanager
    def turn(self, key: str = "") -> Iterator[bool]:
        """Yields True when it is this caller's turn, False when refused (queue full,
        ``key`` already has its ``per_key`` places, or waited too long)."""
        with self._count:
            if self._waiting >= self.queue or self._in_flight[key] >= self.per_key:
                yield False
                return
            self._waiting += 1
            self._in_flight[key] += 1
        try:
            got = self._run.acquire(timeout=self.wait_s)
            with self._count:
                self._waiting -= 1
            if not got:
                yield False
                return
            try:
                yield True
            finally:
                self._run.release()
        finally:
            with self._count:
                self._in_flight[key] -= 1
                if self._in_flight[key] <= 0:
                    del self._in_flight[key]
