"""The study store's one writer thread: every database write of the study runs on it, in
the order it was submitted, so events get gap-free sequence numbers in the order they
happened.

- :meth:`StudyWriter.call` (acknowledged operations) runs a job in its own transaction and
  returns once it is **committed** (SQLite: WAL + ``synchronous=FULL``, so on disk).
- :meth:`StudyWriter.put` (telemetry) queues a job without blocking; queued jobs are
  committed in batches of up to :data:`BATCH`. A batch that fails is counted in
  ``dropped`` and logged; the writer goes on.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy.orm import Session

from server.db.engine import Database

log = logging.getLogger(__name__)

T = TypeVar("T")

#: How long an acknowledged operation waits for its commit before failing.
ACK_TIMEOUT_S = 30.0
#: Most queued telemetry events committed in one transaction.
BATCH = 256


@dataclass
class _Job:
    fn: Callable[[Session], Any]
    future: Future[Any] | None  # None: fire-and-forget telemetry


class StudyWriter:
    """One thread that runs every write job in order and commits it."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._q: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="study-writer", daemon=True)
        self._closed = False
        self.dropped = 0
        self._thread.start()

    def call(self, fn: Callable[[Session], T], timeout: float = ACK_TIMEOUT_S) -> T:
        """Run ``fn`` in a transaction on the writer thread; return once committed."""
        if self._closed:
            raise RuntimeError("the study store is closed")
        fut: Future[T] = Future()
        self._q.put(_Job(fn, fut))
        return fut.result(timeout)

    def put(self, fn: Callable[[Session], Any]) -> None:
        """Queue ``fn`` without waiting (telemetry)."""
        if not self._closed:
            self._q.put(_Job(fn, None))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._q.put(None)
            self._thread.join(10)

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            if job.future is not None:
                self._one(job)
                continue
            batch = [job]
            stop = False
            nxt: _Job | None = None
            while len(batch) < BATCH:
                try:
                    got = self._q.get_nowait()
                except queue.Empty:
                    break
                if got is None:
                    stop = True
                    break
                if got.future is not None:
                    nxt = got
                    break
                batch.append(got)
            self._batch(batch)
            if nxt is not None:
                self._one(nxt)
            if stop:
                return

    def _one(self, job: _Job) -> None:
        assert job.future is not None
        if not job.future.set_running_or_notify_cancel():
            return
        try:
            with self.db.session() as s:
                out = job.fn(s)
        except BaseException as e:
            job.future.set_exception(e)
        else:
            job.future.set_result(out)

    def _batch(self, jobs: list[_Job]) -> None:
        try:
            with self.db.session() as s:
                for j in jobs:
                    j.fn(s)
        except Exception:
            self.dropped += len(jobs)
            log.exception("recording %d telemetry events failed", len(jobs))
