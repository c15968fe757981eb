"""The MCAP writer thread of one recording file.

:class:`McapWriter` owns one file. The console's threads hand it items with
:meth:`McapWriter.put`, which never blocks: the queue is bounded and a full queue drops
the item and counts it (``dropped``, also written into the file on ``/recording``
every second). Everything else — JPEG/PNG encoding of camera frames, building the
messages, serialising and compressing — happens on the writer's own thread.

Crash safety: the writer finishes the current chunk and flushes the file every
``flush_s`` (default 0.5 s), so a ``kill -9`` loses at most that much plus what was
queued. A file that was not closed has no summary section; :mod:`server.recording.reader`
reads it anyway and ``grasp recording repair`` rewrites it with one.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    Quaternion,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from server.recording import channels as ch
from server.runtime.telemetry import Snapshot, encode_jpeg

log = logging.getLogger(__name__)

#: How often the file is made readable up to now (chunk finished, flushed).
FLUSH_S = 0.5
#: Items waiting for the writer before new ones are dropped (~8 s of 30 Hz ticks).
MAX_QUEUE = 256
CHUNK_BYTES = 1 << 20
#: Niceness of the writer thread (Linux): behind the control loop when CPUs are busy.
WRITER_NICE = 10

# The camera's optical frame (z forward, x right, y down) in the forearm frame (x forward,
# z up): columns are the optical axes in forearm coordinates.
_CAMERA_IN_FOREARM = ch.quat_from_matrix(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
)


@dataclass
class WriterStats:
    path: Path
    messages: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    ticks: int = 0
    tick_gaps: int = 0
    flushes: int = 0
    bytes: int = 0
    started_wall: float = 0.0
    seconds: float = 0.0
    error: str | None = None
    bad_items: int = 0

    def total(self) -> int:
        return sum(self.messages.values())


def _ts(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def encode_frame(rgb: Any, fmt: str, quality: int) -> bytes:
    """The camera frame as stored: JPEG (what the console streams) or lossless PNG."""
    if fmt == "jpeg":
        return encode_jpeg(rgb, quality)
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    return bytes(buf.tobytes())


class McapWriter:
    """Writes one recording; see the module docstring. ``metadata`` goes into the file's
    ``grasp`` metadata record; ``scene`` (a ``SceneUpdate``) is written at the start and
    every 2 s; ``settings_of`` is read with each tick (on the caller's thread) and written
    when it changed."""

    def __init__(
        self,
        path: Path,
        *,
        metadata: dict[str, str] | None = None,
        scene: SceneUpdate | None = None,
        settings_of: Callable[[], Any] | None = None,
        camera_format: str = "jpeg",
        jpeg_quality: int = 80,
        max_queue: int = MAX_QUEUE,
        flush_s: float = FLUSH_S,
        on_flush: Callable[[WriterStats], None] | None = None,
        on_closed: Callable[[WriterStats], None] | None = None,
        opener: Callable[[Path], Any] | None = None,
    ) -> None:
        """``opener``: makes the file object the MCAP is written to (default: the MCAP
        library creates ``path``); tests give one that fails like a full disk."""
        if camera_format not in ("jpeg", "png"):
            raise ValueError(f"camera_format must be jpeg or png, got {camera_format!r}")
        self.path = Path(path)
        self.camera_format = camera_format
        self.jpeg_quality = int(jpeg_quality)
        self.flush_s = float(flush_s)
        self.metadata = dict(metadata or {})
        self.scene = scene
        self.settings_of = settings_of
        self.on_flush = on_flush
        self.on_closed = on_closed
        self.opener = opener
        self._io: _SeenErrors | None = None
        self.stats = WriterStats(self.path)
        self._q: queue.Queue[tuple[Any, ...] | None] = queue.Queue(maxsize=max_queue)
        self._offset_ns = time.time_ns() - time.monotonic_ns()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._opened = threading.Event()
        self._closed = threading.Event()
        self._dropped_lock = threading.Lock()

    # -- any thread: never blocks ------------------------------------------------------------
    def start(self) -> None:
        """Open the file (on the writer thread); raises when it cannot be created."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._thread.start()
        self._opened.wait(30)
        if self.stats.error is not None:
            raise OSError(self.stats.error)
        if self.settings_of is not None:  # the settings at the start, before any tick
            self.put(("settings", self.settings_of(), time.time_ns()))

    def wall_ns(self, mono_s: float) -> int:
        """A monotonic time (s) as wall-clock nanoseconds."""
        return int(mono_s * 1e9) + self._offset_ns

    def put(self, item: tuple[Any, ...]) -> bool:
        try:
            self._q.put_nowait(item)
            return True
        except queue.Full:
            with self._dropped_lock:
                self.stats.dropped += 1
            return False

    def tick(self, snap: Snapshot, pose: Any = None) -> bool:
        # The settings as they are at this tick (read here, on the caller's thread: the
        # writer thread may reach this tick after a later settings change).
        settings = self.settings_of() if self.settings_of is not None else None
        return self.put(("tick", snap, pose, settings, time.time_ns()))

    def event(self, topic: str, payload: dict[str, Any], *, log_ns: int | None = None) -> bool:
        return self.put(("event", topic, payload, time.time_ns() if log_ns is None else log_ns))

    def close(self, *, wait: bool = True, timeout: float = 30.0) -> WriterStats:
        """Finish the file (summary, footer). ``wait`` False returns at once; the writer
        thread finishes what is queued first."""
        while True:
            try:
                self._q.put(None, timeout=1.0)
                break
            except queue.Full:
                if not self._thread.is_alive():
                    break
        if wait:
            self._closed.wait(timeout)
        return self.stats

    @property
    def queued(self) -> int:
        return self._q.qsize()

    # -- writer thread ------------------------------------------------------------------------
    def _run(self) -> None:
        _lower_thread_priority(WRITER_NICE)
        try:
            self._open()
        except Exception as e:
            self.stats.error = f"cannot create recording {self.path}: {e}"
            log.error("%s", self.stats.error)
            self._opened.set()
            self._closed.set()
            return
        self._opened.set()
        try:
            self._loop()
        except Exception as e:  # never let a recording fault reach the console
            self.stats.error = f"{type(e).__name__}: {e}{self._io_cause()}"
            log.exception("recording %s failed; the file holds what was flushed", self.path)
        finally:
            try:
                self._writer.close()
            except Exception:
                log.exception("closing recording %s failed", self.path)
            self.stats.seconds = time.time() - self.stats.started_wall
            self.stats.bytes = self.path.stat().st_size if self.path.exists() else 0
            self._closed.set()
            log.info(
                "recording %s closed: %d messages, %d dropped, %.1f s, %d bytes",
                self.path,
                self.stats.total(),
                self.stats.dropped,
                self.stats.seconds,
                self.stats.bytes,
            )
            if self.on_closed is not None:
                try:
                    self.on_closed(self.stats)
                except Exception:
                    log.exception("recording closed callback failed")

    def _io_cause(self) -> str:
        """What the operating system said, when the MCAP library hides it (it reports
        only "I/O error"): the file object's own error, else a test write beside it."""
        if self._io is not None and self._io.error is not None:
            return f" ({self._io.error})"
        probe = self.path.parent / f".{self.path.name}.write-test"
        try:
            with open(probe, "wb") as f:
                f.write(b"\0" * 4096)
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            return f" ({e})"
        finally:
            with contextlib.suppress(OSError):
                probe.unlink()
        return ""

    def _open(self) -> None:
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(
            compression=MCAPCompression.Zstd,
            chunk_size=CHUNK_BYTES,
            compression_threads=0,  # no extra threads: the machine's cores are the loop's
            profile="",
        )
        self._io = None
        target: Any = self.path
        if self.opener is not None:
            target = self._io = _SeenErrors(self.opener(self.path))
        self._writer = foxglove.open_mcap(target, context=self._ctx, writer_options=opts)
        self._camera = CompressedImageChannel("/camera", context=self._ctx)
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = SceneUpdateChannel("/scene", context=self._ctx)
        self._json: dict[str, foxglove.Channel] = {}
        for topic, (name, schema) in ch.JSON_SCHEMAS.items():
            self._json[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=_json_bytes(schema)),
                message_encoding="json",
                context=self._ctx,
            )
        self.stats.started_wall = time.time()
        if self.metadata:
            self._writer.write_metadata("grasp", self.metadata)
        self._last_frame: tuple[str, int, float] | None = None
        self._last_tick: int | None = None
        self._last_autonomy: dict[str, Any] | None = None
        self._last_reach: dict[str, Any] | None = None
        self._last_settings: dict[str, Any] | None = None
        self._settings_ns = 0  # log time of the last /settings (they never go back)
        self._next_scene = 0.0
        self._next_status = time.monotonic() + 1.0

    def _count(self, topic: str) -> None:
        self.stats.messages[topic] = self.stats.messages.get(topic, 0) + 1

    def _log_json(self, topic: str, msg: dict[str, Any], ns: int) -> None:
        self._json[topic].log(_json_bytes(msg), log_time=ns)
        self._count(topic)

    def _loop(self) -> None:
        last_flush = time.monotonic()
        dirty = False
        while True:
            try:
                item = self._q.get(timeout=self.flush_s)
            except queue.Empty:
                item = ()
            if item is None:
                return
            now_ns = time.time_ns()
            if item:
                try:
                    if item[0] == "tick":
                        self._write_tick(item[1], item[2], item[3], item[4])
                    elif item[0] == "settings":
                        self._write_settings(item[1], item[2])
                    else:
                        _, topic, payload, ns = item
                        self._log_json(topic, payload, ns)
                except (ValueError, TypeError, KeyError, AttributeError) as e:
                    self.stats.bad_items += 1
                    if self.stats.bad_items == 1:
                        log.warning("recording: an item could not be written: %s", e)
                dirty = True
            mono = time.monotonic()
            if self.scene is not None and mono >= self._next_scene:
                self._scene.log(self.scene, log_time=now_ns)
                self._count("/scene")
                self._next_scene = mono + 2.0
                dirty = True
            if mono >= self._next_status:
                self._log_json(
                    "/recording",
                    {
                        "dropped": self.stats.dropped,
                        "queued": self._q.qsize(),
                        "ticks": self.stats.ticks,
                        "tick_gaps": self.stats.tick_gaps,
                    },
                    now_ns,
                )
                self._next_status = mono + 1.0
                dirty = True
            if dirty and mono - last_flush >= self.flush_s:
                self._writer.flush()
                self.stats.flushes += 1
                last_flush = mono
                dirty = False
                log.debug(
                    "recording %s flushed: %d ticks, %d messages",
                    self.path.name,
                    self.stats.ticks,
                    self.stats.total(),
                )
                if self.on_flush is not None:
                    self.on_flush(self.stats)

    def _write_settings(self, settings: Any, ns: int) -> None:
        """``/settings`` when they differ from the last ones written, stamped when they
        were read (never before the previous ``/settings``)."""
        cur = settings.model_dump() if hasattr(settings, "model_dump") else dict(settings)
        if cur != self._last_settings:
            self._last_settings = cur
            self._settings_ns = max(ns, self._settings_ns)
            self._log_json("/settings", cur, self._settings_ns)

    def _write_tick(
        self, snap: Snapshot, pose: Any, settings: Any = None, read_ns: int = 0
    ) -> None:
        tick = snap.tick
        ns = self.wall_ns(float(tick.t))
        idx = int(tick.index)
        if self._last_tick is not None and idx > self._last_tick + 1:
            self.stats.tick_gaps += idx - self._last_tick - 1
        self._last_tick = idx
        self.stats.ticks += 1
        if settings is not None:
            self._write_settings(settings, read_ns or ns)
        frame = tick.frame
        if frame is not None:
            key = (frame.source, int(frame.index), float(frame.t))
            if key != self._last_frame:
                self._last_frame = key
                fns = self.wall_ns(float(frame.t))
                data = encode_frame(frame.rgb, self.camera_format, self.jpeg_quality)
                self._camera.log(
                    CompressedImage(
                        timestamp=_ts(fns), frame_id="camera", data=data, format=self.camera_format
                    ),
                    log_time=ns,
                )
                self._count("/camera")
                est = ch.estimate_message(snap)
                if est is not None:
                    self._log_json("/estimate", est, ns)
        self._log_json("/arm", ch.arm_message(snap), ns)
        self._log_json("/loop", ch.loop_message(snap), ns)
        auto = ch.autonomy_message(snap)
        if self._last_autonomy is None or {**auto, "tick": 0} != {
            **self._last_autonomy,
            "tick": 0,
        }:
            self._last_autonomy = auto
            self._log_json("/autonomy", auto, ns)
        reach = snap.reach.model_dump()
        if reach != self._last_reach:
            self._last_reach = reach
            self._log_json("/reach", reach, ns)
        if pose is not None:
            pos, forward, roll = pose
            q = ch.forearm_rotation(forward, float(roll))
            w = ch.wrist_rotation(float(tick.arm.wrist_deg))
            stamp = _ts(ns)
            self._tf.log(
                FrameTransforms(
                    transforms=[
                        _transform(stamp, "world", "forearm", tuple(map(float, pos)), q),
                        _transform(stamp, "forearm", "wrist", (0.0, 0.0, 0.0), w),
                        _transform(stamp, "forearm", "camera", (0.0, 0.0, 0.0), _CAMERA_IN_FOREARM),
                    ]
                ),
                log_time=ns,
            )
            self._count("/tf")


class _SeenErrors:
    """A file object that remembers the last OSError it raised (the MCAP library turns
    it into a bare "I/O error")."""

    def __init__(self, f: Any) -> None:
        self._f = f
        self.error: OSError | None = None

    def _call(self, name: str, *args: Any) -> Any:
        try:
            return getattr(self._f, name)(*args)
        except OSError as e:
            self.error = e
            raise

    def write(self, data: Any) -> Any:
        return self._call("write", data)

    def seek(self, *args: Any) -> Any:
        return self._call("seek", *args)

    def tell(self) -> Any:
        return self._call("tell")

    def flush(self) -> Any:
        return self._call("flush")

    def close(self) -> Any:
        return self._call("close")


def _lower_thread_priority(nice: int) -> None:
    """Make the calling thread ``nice`` steps nicer (Linux threads have their own
    niceness; raising it needs no privilege). Elsewhere nothing changes."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except (AttributeError, OSError) as e:
        log.debug("recording writer keeps its priority: %s", e)


def _transform(
    stamp: Timestamp,
    parent: str,
    child: str,
    xyz: tuple[float, ...],
    q: tuple[float, ...],
) -> FrameTransform:
    return FrameTransform(
        timestamp=stamp,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
        rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _json_bytes(obj: Any) -> bytes:
    import json

    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
