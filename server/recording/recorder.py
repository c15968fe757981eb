"""Console recording: which file is being written and what goes into it.

:class:`ConsoleRecording` hangs off a console backend (``server.runtime.console.Console`` or
``server.runtime.loop_process.LoopProcess``): its tick listener and input listener only queue
(:meth:`McapWriter.put` never blocks), the writer thread does the rest. It records

* each study session, always, into ``session-<id>-<UTC time>.mcap`` (a resumed session
  gets a new file; the session lists all of its files, :meth:`StudyService.link_recording`);
* free runs when ``free_run`` is on (``grasp serve --record DIR``): ``run-<UTC time>.mcap``
  from start-up to shutdown, split around study sessions.

Lease changes come from ``auth.lease`` (:meth:`on_lease`), study events from the study
service (:meth:`on_study_event`).

It never claims to record what it does not: a file that cannot be created (a read-only
or full folder) or whose writer fails mid-run (the disk filled) ends the claim at once
(:meth:`state` says ``recording: false`` with the ``error``), and ``note`` is told
(``grasp serve`` writes it into the running study session as a ``recording`` event:
which file, from when, why). :meth:`problem` says why recording cannot work now — the
last failure, or, while no file is open, a test write into the folder (the health check
and the start of a study session ask it; a test write rather than permission bits,
which say nothing when the console runs as root).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.recording.writer import McapWriter, WriterStats
from server.runtime.telemetry import Snapshot

log = logging.getLogger(__name__)

#: problem(): a test write at most this often (health is asked every 2 s per page)
PROBE_EVERY_S = 2.0
#: Operator messages that are not recorded (one per connection every 100 ms).
NOT_RECORDED = frozenset({"heartbeat"})
#: Session events the study recorder (server/study/recorder.py) makes from the console's
#: own stream: the recording has those on its own channels at full rate.
STUDY_TRACE_KINDS = frozenset({"estimate", "wrist", "manual", "autonomous", "settings"})


def _stamp() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")


class ConsoleRecording:
    def __init__(
        self,
        directory: Path,
        *,
        pose_of: Callable[[], Any] | None = None,
        settings_of: Callable[[], Any] | None = None,
        scene: Any = None,
        metadata: Callable[[], dict[str, str]] | None = None,
        camera_format: str = "jpeg",
        jpeg_quality: int = 80,
        free_run: bool = False,
        link: Callable[[int, str], None] | None = None,
        max_queue: int | None = None,
        flush_s: float | None = None,
        on_flush: Callable[[WriterStats], None] | None = None,
        note: Callable[[int | None, dict[str, Any]], None] | None = None,
        opener: Callable[[Path], Any] | None = None,
    ) -> None:
        """``note(session_id, data)``: told when a file could not be made or failed
        (``data``: ``state`` ``not_recorded`` or ``failed``, ``file``, ``reason``);
        ``opener``: see :class:`McapWriter`."""
        self.directory = Path(directory)
        self.note = note
        self._failure: str | None = None
        self._probed: tuple[float, str | None] | None = None  # (when, result)
        self.pose_of = pose_of
        self.settings_of = settings_of
        self.scene = scene
        self.metadata = metadata  # read at each file's start
        self.camera_format = camera_format
        self.jpeg_quality = jpeg_quality
        self.free_run = free_run
        self.link = link
        self._writer_kw: dict[str, Any] = {}
        if max_queue is not None:
            self._writer_kw["max_queue"] = max_queue
        if flush_s is not None:
            self._writer_kw["flush_s"] = flush_s
        if on_flush is not None:
            self._writer_kw["on_flush"] = on_flush
        if opener is not None:
            self._writer_kw["opener"] = opener
        self._lock = threading.Lock()
        self._writer: McapWriter | None = None
        self._session: int | None = None
        self.finished: list[WriterStats] = []
        self._backend: Any = None

    # -- wiring ---------------------------------------------------------------------------
    def attach(self, backend: Any) -> None:
        backend.tick_listeners.append(self.on_tick)
        inputs = getattr(backend, "input_listeners", None)
        if inputs is not None:
            inputs.append(self.on_input)
        self._backend = backend

    def detach(self) -> None:
        b = self._backend
        if b is None:
            return
        if self.on_tick in b.tick_listeners:
            b.tick_listeners.remove(self.on_tick)
        inputs = getattr(b, "input_listeners", None)
        if inputs is not None and self.on_input in inputs:
            inputs.remove(self.on_input)
        self._backend = None

    # -- files ------------------------------------------------------------------------------
    @property
    def path(self) -> Path | None:
        w = self._writer
        return None if w is None else w.path

    @property
    def writer(self) -> McapWriter | None:
        return self._writer

    def start(self, name: str, **metadata: str) -> Path:
        """Close the current file (if any) and start ``directory/name``."""
        with self._lock:
            self._close_locked(wait=False)
            path = self.directory / name
            w = McapWriter(
                path,
                metadata={**self._metadata(), **metadata, "file": name},
                scene=self.scene,
                settings_of=self.settings_of,
                camera_format=self.camera_format,
                jpeg_quality=self.jpeg_quality,
                on_closed=self._on_closed,
                **self._writer_kw,
            )
            try:
                w.start()
            except OSError as e:
                self._failure = str(e)
                raise
            self._writer = w
            self._failure = None
        log.info("recording to %s", path)
        return path

    def _on_closed(self, stats: WriterStats) -> None:
        """A writer finished (its own thread): a failed one ends the claim to record."""
        self.finished.append(stats)
        if stats.error is None:
            return
        with self._lock:
            w = self._writer
            if w is None or w.path != stats.path:
                return  # closed on purpose before it failed
            self._writer = None
            session = self._session
            self._failure = f"recording {stats.path.name} failed: {stats.error}"
        log.error("%s; nothing more is recorded until a new file starts", self._failure)
        self._tell(session, {"state": "failed", "file": stats.path.name, "reason": stats.error})

    def _tell(self, session: int | None, data: dict[str, Any]) -> None:
        if self.note is None:
            return
        try:
            self.note(session, data)
        except Exception:
            log.exception("recording note failed")

    def problem(self) -> str | None:
        """Why recording cannot work now, or None: the last failure, else (while no file
        is open) whether a small file can be written into the folder."""
        if self._failure is not None:
            return self._failure
        if self._writer is not None:
            return None  # a file is being written
        now = time.monotonic()
        cached = self._probed
        if cached is not None and now - cached[0] < PROBE_EVERY_S:
            return cached[1]
        got = self.probe()
        self._probed = (now, got)
        return got

    def probe(self) -> str | None:
        """Whether a small file can be written into the folder now: None, or why not."""
        probe = self.directory / f".write-test-{os.getpid()}-{threading.get_ident()}"
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            with open(probe, "wb") as f:
                f.write(b"\0" * 4096)
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            return f"recordings cannot be written to {self.directory}: {e}"
        finally:
            with contextlib.suppress(OSError):
                probe.unlink()
        return None

    def _metadata(self) -> dict[str, str]:
        if self.metadata is None:
            return {}
        try:
            return {str(k): str(v) for k, v in self.metadata().items()}
        except Exception:
            log.exception("recording metadata unavailable")
            return {}

    def set_free_run(self, on: bool) -> None:
        """The console's record toggle: start (or stop) recording free runs now; a
        running study session's file is not touched (it ends with the session)."""
        self.free_run = bool(on)
        if self._session is not None:
            return
        if on and self._writer is None:
            self.start_free_run()
        elif not on and self._writer is not None:
            self.stop(wait=True)  # the file is complete when this returns

    def state(self) -> dict[str, Any]:
        """What is being recorded now (``GET /api/recording``)."""
        w = self._writer
        return {
            "recording": w is not None,
            "file": None if w is None else w.path.name,
            "session_id": self._session,
            "free_run": self.free_run,
            "dropped": 0 if w is None else w.stats.dropped,
            "error": self._failure,
        }

    def start_free_run(self) -> Path:
        return self.start(f"run-{_stamp()}.mcap", kind="free_run")

    def stop(self, *, wait: bool = True) -> WriterStats | None:
        with self._lock:
            return self._close_locked(wait=wait)

    def _close_locked(self, *, wait: bool) -> WriterStats | None:
        w, self._writer = self._writer, None
        return None if w is None else w.close(wait=wait)

    def close(self) -> None:
        """Shutdown: finish the current file."""
        self.stop(wait=True)

    # -- listeners (never block) -----------------------------------------------------------
    def on_tick(self, snap: Snapshot) -> None:
        w = self._writer
        if w is None:
            return
        pose = None
        if self.pose_of is not None:
            try:
                pose = self.pose_of()
            except Exception:  # a pose is a nicety; the tick is recorded without it
                log.debug("no pose for the recording", exc_info=True)
        w.tick(snap, pose)

    def on_settings(self) -> None:
        """The settings changed outside a tick (a switch of run folder): write them now,
        without waiting for the next tick to carry them."""
        w = self._writer
        if w is None or self.settings_of is None:
            return
        w.put(("settings", self.settings_of(), time.time_ns()))

    def on_input(self, msg: Any, source: str | None) -> None:
        w = self._writer
        if w is None or msg.type in NOT_RECORDED:
            return
        body = msg.model_dump() if hasattr(msg, "model_dump") else dict(msg)
        w.event(
            "/input",
            {"type": msg.type, "key": body.get("key"), "source": source, "message": body},
        )

    def on_lease(self, action: str, by: str, state: Any) -> None:
        w = self._writer
        if w is None:
            return
        w.event(
            "/lease",
            {
                "action": action,
                "by": by,
                "holder": getattr(state, "holder", None),
                "pending": getattr(state, "pending", None),
            },
        )

    def on_study_event(self, session_id: int, kind: str, t: float, data: dict[str, Any]) -> None:
        """A study event (the study service's writer thread): starts and stops the
        session's file and writes the event into it."""
        if kind in STUDY_TRACE_KINDS:
            return
        payload = {"session_id": int(session_id), "kind": kind, "t": float(t), "data": _plain(data)}
        if kind in ("start", "resume"):
            name = f"session-{int(session_id)}-{_stamp()}.mcap"
            try:
                self.start(name, kind="study_session", session_id=str(session_id))
            except OSError as e:
                log.error("session %s is not recorded: %s", session_id, e)
                self._tell(
                    int(session_id), {"state": "not_recorded", "file": name, "reason": str(e)}
                )
                return
            self._session = int(session_id)
            if self.link is not None:
                self.link(int(session_id), name)
        w = self._writer
        if w is not None and self._session == int(session_id):
            w.event("/study", payload)
        if kind == "stop" and self._session == int(session_id):
            self._session = None
            self.stop(wait=False)
            if self.free_run:
                self.start_free_run()


def _plain(data: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(json.dumps(data, default=str))
    return out
