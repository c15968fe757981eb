"""The telemetry hub: newest control-loop state in, coalesced streams out.

The control loop calls :meth:`TelemetryHub.publish` from its own thread on every tick.
That call only swaps a reference under a lock and schedules one wake-up on the
server's event loop, so it never blocks on a client.

Each WebSocket client gets its own sender coroutine (:meth:`TelemetryHub.stream`). It
waits until something newer than what it last sent exists, then sends *the newest*
message. A client whose socket is slow is still awaiting its previous send while
ticks go by; when it returns it skips straight to the newest message ("keep newest,
flush"). A slow client therefore never slows the loop or any other client, and the
number of messages it skipped is counted.

The server's send returning does not mean the client has *handled* a message: a browser
whose main thread is busy (rendering, a long task) keeps receiving into an unbounded
queue of its own, and catches up on seconds of stale state when it is free. A client
that asks for flow control (:class:`Credit`, ``/ws/telemetry?window=N``) is sent at most
N messages it has not answered with a credit; while it has none, its sender waits, and
when credit comes back it sends the newest state, never the ones in between.

Telemetry JSON is encoded once per published tick no matter how many clients there
are. Camera frames are JPEG-encoded at most once per frame and at most ``camera_hz``
times a second, shared by every camera client.

When the source of the state stops (the loop process died), :meth:`TelemetryHub.set_down`
says why: every telemetry client gets one ``error`` message with the reason (and nothing
stale after it), the camera streams send nothing and :meth:`TelemetryHub.latest_jpeg`
answers None, so no stream passes the last state off as live. ``set_down(None)`` once
the source runs again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

from core.frame import Frame
from core.jpeg import encode_jpeg
from hardware.base import ArmState, ServoCommand
from models.inference.estimate import Estimate
from server.wire.protocol import (
    NO_REACH,
    Autonomy,
    AutonomyStateName,
    ErrorMessage,
    Gripper,
    Mode,
    Reach,
    TelemetryMessage,
    Wrist,
)

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(slots=True)
class ClientStats:
    """What one client's sender did: messages sent and stale messages skipped."""

    name: str
    sent: int = 0
    skipped: int = 0
    last_seq: int = 0


class Credit:
    """Flow control of one client: at most ``window`` messages sent and not yet handled.

    The sender :meth:`take` s one per message; the client's credit messages :meth:`grant`
    them back (never above ``window``). Event-loop side only."""

    __slots__ = ("_ready", "available", "closed", "window")

    def __init__(self, window: int) -> None:
        if window < 1:
            raise ValueError(f"the flow-control window must be at least 1, got {window}")
        self.window = int(window)
        self.available = self.window
        self.closed = False
        self._ready = asyncio.Event()
        self._ready.set()

    def grant(self, n: int = 1) -> None:
        if n < 1:
            raise ValueError(f"a credit grants at least 1 message, got {n}")
        self.available = min(self.window, self.available + int(n))
        self._ready.set()

    def take(self) -> None:
        self.available -= 1
        if self.available <= 0:
            self._ready.clear()

    def close(self) -> None:
        """Wake a sender waiting for credit (the stream is ending)."""
        self.closed = True
        self._ready.set()

    async def ready(self) -> None:
        """Return once a message may be sent (or :meth:`close` was called)."""
        await self._ready.wait()


class _Client:
    __slots__ = ("credit", "event", "stats", "told_down")

    def __init__(self, name: str, credit: Credit | None = None) -> None:
        self.event = asyncio.Event()
        self.stats = ClientStats(name)
        self.told_down: str | None = None  # the outage this client was told of
        self.credit = credit


class TelemetryHub(Generic[T]):
    """Keeps the newest published item and streams it to clients, coalesced.

    ``encode(item, seq)`` turns a published item into the JSON text sent to clients
    (called lazily, on the server's event loop, at most once per item). ``frame_of``
    extracts the camera frame of an item (``None`` for no camera stream).
    """

    def __init__(
        self,
        encode: Callable[[T, int], str],
        *,
        frame_of: Callable[[T], Frame | None] | None = None,
        camera_hz: float = 15.0,
        jpeg_quality: int = 80,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if camera_hz <= 0:
            raise ValueError(f"camera_hz must be positive, got {camera_hz}")
        self._encode = encode
        self._frame_of = frame_of
        self.camera_hz = float(camera_hz)
        self.jpeg_quality = int(jpeg_quality)
        self._clock = clock
        self._lock = threading.Lock()
        self._item: T | None = None
        self._seq = 0
        self._published_at = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake_pending = False
        self._clients: set[_Client] = set()
        self._camera_clients: set[_Client] = set()
        # Encoded telemetry for one seq (event-loop side only).
        self._text_seq = -1
        self._text = ""
        self.encodes = 0
        # JPEG cache: (frame index, bytes), next time an encode is allowed.
        self._jpeg: tuple[int, bytes] | None = None
        self._jpeg_next = 0.0
        self._jpeg_lock: asyncio.Lock | None = None
        self.jpeg_encodes = 0
        self._down: str | None = None
        self._down_seq = 0  # counts outages, so a second one is told again

    # -- loop-thread side ----------------------------------------------------------------
    def publish(self, item: T) -> None:
        """Store ``item`` as the newest state and wake the senders. Never blocks."""
        with self._lock:
            self._item = item
            self._seq += 1
            self._published_at = self._clock()
            loop = self._loop
            if loop is None or self._wake_pending:
                return
            self._wake_pending = True
        try:
            loop.call_soon_threadsafe(self._wake)
        except RuntimeError:  # the event loop has closed
            with self._lock:
                self._wake_pending = False
                self._loop = None

    def set_down(self, reason: str | None) -> None:
        """The source has stopped (``reason``) or, with None, runs again. Any thread."""
        with self._lock:
            if reason is not None and self._down is None:
                self._down_seq += 1
            self._down = reason
            if reason is not None:
                self._jpeg = None  # the last frame is not served as if it were live
            loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._wake)

    @property
    def down(self) -> str | None:
        """Why the source has stopped; None while it runs."""
        with self._lock:
            return self._down

    def _down_notice(self) -> tuple[str, str] | None:
        with self._lock:
            if self._down is None:
                return None
            return f"{self._down_seq}:{self._down}", self._down

    def latest(self) -> tuple[int, T] | None:
        """(sequence number, newest item), or None before the first publish."""
        with self._lock:
            if self._item is None:
                return None
            return self._seq, self._item

    @property
    def seq(self) -> int:
        with self._lock:
            return self._seq

    # -- event-loop side -------------------------------------------------------------------
    def attach(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        """Bind to the event loop the senders run on (call from that loop)."""
        loop = loop or asyncio.get_running_loop()
        with self._lock:
            self._loop = loop
            self._wake_pending = False
        self._jpeg_lock = asyncio.Lock()

    def detach(self) -> None:
        with self._lock:
            self._loop = None
        for c in (*self._clients, *self._camera_clients):
            c.event.set()
            if c.credit is not None:
                c.credit.close()

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
        for c in self._clients:
            c.event.set()
        for c in self._camera_clients:
            c.event.set()

    def encoded_latest(self) -> tuple[int, str] | None:
        """(seq, JSON text) of the newest item, encoded at most once per seq."""
        got = self.latest()
        if got is None:
            return None
        seq, item = got
        if seq != self._text_seq:
            self._text = self._encode(item, seq)
            self._text_seq = seq
            self.encodes += 1
        return seq, self._text

    def client_stats(self) -> list[ClientStats]:
        return [c.stats for c in self._clients]

    @property
    def telemetry_clients(self) -> int:
        return len(self._clients)

    @property
    def camera_clients(self) -> int:
        return len(self._camera_clients)

    @contextlib.asynccontextmanager
    async def _registered(
        self, pool: set[_Client], name: str, credit: Credit | None = None
    ) -> AsyncIterator[_Client]:
        if self._loop is None:
            self.attach()
        client = _Client(name, credit)
        client.event.set()  # send the current state straight away
        pool.add(client)
        try:
            yield client
        finally:
            pool.discard(client)

    async def stream(
        self,
        send: Callable[[str], Awaitable[None]],
        *,
        name: str = "client",
        stats_out: list[ClientStats] | None = None,
        credit: Credit | None = None,
    ) -> None:
        """Send the newest telemetry to one client until ``send`` raises or cancelled.
        With ``credit``, a message is sent only while the client has credit left."""
        async with self._registered(self._clients, name, credit) as client:
            if stats_out is not None:
                stats_out.append(client.stats)
            st = client.stats
            while True:
                if credit is not None:
                    await credit.ready()  # the client has handled enough: newest next
                await client.event.wait()
                client.event.clear()
                if self._loop is None:
                    return  # detached: the server is shutting down
                down = self._down_notice()
                if down is not None:
                    if client.told_down != down[0]:
                        client.told_down = down[0]
                        await send(ErrorMessage(type="error", error=down[1]).model_dump_json())
                    continue
                got = self.encoded_latest()
                if got is None or got[0] == st.last_seq:
                    continue
                seq, text = got
                if st.last_seq:
                    st.skipped += max(0, seq - st.last_seq - 1)
                st.last_seq = seq
                if credit is not None:
                    credit.take()
                await send(text)
                st.sent += 1

    # -- camera ------------------------------------------------------------------------------
    async def latest_jpeg(self) -> tuple[int, bytes] | None:
        """(frame index, JPEG) of the newest frame, encoded at most once per frame and
        at most ``camera_hz`` times a second; None while there is no frame or the source
        is down (:meth:`set_down`)."""
        if self._frame_of is None or self.down is not None:
            return None
        got = self.latest()
        if got is None:
            return None
        if self._jpeg_lock is None:
            self._jpeg_lock = asyncio.Lock()
        async with self._jpeg_lock:
            got = self.latest()
            frame = self._frame_of(got[1]) if got is not None else None
            if frame is None or self.down is not None:
                return self._jpeg if self.down is None else None
            now = self._clock()
            cached = self._jpeg
            if cached is not None and (cached[0] == frame.index or now < self._jpeg_next):
                return cached
            data = await asyncio.to_thread(encode_jpeg, frame.rgb, self.jpeg_quality)
            self.jpeg_encodes += 1
            self._jpeg = (frame.index, data)
            self._jpeg_next = now + 1.0 / self.camera_hz
            return self._jpeg

    async def camera_frames(self, *, name: str = "camera") -> AsyncIterator[bytes]:
        """Yield each new JPEG for one camera client (coalesced, rate-capped)."""
        async with self._registered(self._camera_clients, name) as client:
            last = -1
            while True:
                await client.event.wait()
                client.event.clear()
                if self._loop is None:
                    return
                got = await self.latest_jpeg()
                if got is None or got[0] == last:
                    wait = self._jpeg_next - self._clock()
                    if got is not None and wait > 0:
                        # A newer frame exists but the rate cap holds it back.
                        await asyncio.sleep(wait)
                        client.event.set()
                    continue
                last = got[0]
                client.stats.sent += 1
                yield got[1]


# -- control-loop tick → wire message ------------------------------------------------------


class _AutonomyLike(Protocol):
    @property
    def state(self) -> object: ...
    @property
    def suspended_until(self) -> float | None: ...
    @property
    def reason(self) -> str: ...


class TickLike(Protocol):
    """What the hub reads from a control-loop tick (``server.control.loop.Tick``)."""

    @property
    def index(self) -> int: ...
    @property
    def t(self) -> float: ...
    @property
    def frame(self) -> Frame | None: ...
    @property
    def estimate(self) -> Estimate | None: ...
    @property
    def command(self) -> ServoCommand: ...
    @property
    def arm(self) -> ArmState: ...
    @property
    def autonomy(self) -> _AutonomyLike: ...
    @property
    def timings_ms(self) -> Mapping[str, float]: ...
    @property
    def overruns(self) -> int: ...
    @property
    def faults(self) -> Sequence[str]: ...
    @property
    def frame_age_s(self) -> float | None: ...


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the console publishes per tick: the tick plus the settings in force then."""

    tick: TickLike
    class_names: tuple[str, ...]
    threshold: float
    mode: Mode
    reach: Reach = NO_REACH

    def frame(self) -> Frame | None:
        return self.tick.frame


def _finite(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _state_name(state: object) -> AutonomyStateName:
    name = str(getattr(state, "value", state))
    if name not in ("active", "holding", "suspended", "blocked"):
        raise ValueError(f"unknown autonomy state {state!r}")
    return name  # type: ignore[return-value]


def telemetry_message(snap: Snapshot, seq: int) -> TelemetryMessage:
    """The wire message for one published snapshot."""
    tick = snap.tick
    est = tick.estimate
    frame = tick.frame
    latency = {f"loop.{k}": float(v) for k, v in tick.timings_ms.items()}
    if est is not None:
        latency.update({f"model.{k}": float(v) for k, v in est.latency_ms.items()})
    faults = [str(f) for f in tick.faults]
    arm = tick.arm
    return TelemetryMessage(
        type="telemetry",
        seq=seq,
        tick=int(tick.index),
        t=float(tick.t),
        frame_id=None if frame is None else int(frame.index),
        frame_t=None if frame is None else float(frame.t),
        frame_age_s=_finite(tick.frame_age_s),
        class_names=list(snap.class_names),
        probs=None if est is None else [float(p) for p in est.probs],
        target=None if est is None else int(est.target),
        target_name=None if est is None else est.target_name,
        entropy=None if est is None else _finite(est.entropy),
        mutual_info=None if est is None else _finite(est.mutual_info),
        data_uncertainty=None if est is None else _finite(est.data_uncertainty),
        p_calibrated=None if est is None else _finite(est.p_calibrated),
        model=None if est is None else est.model,
        threshold=float(snap.threshold),
        mode=snap.mode,
        autonomy=Autonomy(
            state=_state_name(tick.autonomy.state),
            suspended_until=_finite(tick.autonomy.suspended_until),
            reason=tick.autonomy.reason or None,
            estop=bool(getattr(tick.autonomy, "estop", False)),
        ),
        wrist=Wrist(
            commanded_deg=float(tick.command.wrist_deg),
            sent_deg=float(arm.wrist_cmd_deg),
            actual_deg=float(arm.wrist_deg),
        ),
        gripper=Gripper(
            commanded_closed=bool(tick.command.gripper_closed),
            actual_closed=bool(arm.gripper_closed),
        ),
        latency_ms=latency,
        overruns=int(tick.overruns),
        faults=faults,
        devices_healthy=bool(arm.healthy) and not faults,
        reach=snap.reach,
    )


def encode_snapshot(snap: Snapshot, seq: int) -> str:
    return telemetry_message(snap, seq).model_dump_json()


def snapshot_hub(*, camera_hz: float = 15.0, jpeg_quality: int = 80) -> TelemetryHub[Snapshot]:
    """The hub the console uses: publishes :class:`Snapshot`, streams telemetry JSON."""
    return TelemetryHub(
        encode_snapshot, frame_of=Snapshot.frame, camera_hz=camera_hz, jpeg_quality=jpeg_quality
    )
