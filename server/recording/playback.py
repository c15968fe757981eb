"""``grasp replay FILE --serve``: a recording played back in the console, for remote
review. :class:`PlaybackBackend` is a ``server.app.ConsoleBackend`` whose ticks come from
the file instead of a control loop: a player thread rebuilds each recorded tick (camera
frame, estimate, wrist and gripper, autonomy, reach, settings) and publishes it to the
telemetry hub at the recorded pace times ``speed``, so the operator page, observers and
the camera stream show it as they would a live run. ``hello.replay`` (and health's
warnings) say that it is a replay; control messages and settings changes are refused.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import UserError
from core.frame import Frame
from hardware.base import ArmState, ServoCommand
from server.backend import Listeners
from server.control.loop import Tick
from server.control.wrist import AutonomyState, AutonomyStatus
from server.recording.channels import estimate_from_message
from server.recording.reader import messages, read_records
from server.recording.replay import decode_image
from server.runtime.telemetry import Snapshot, TelemetryHub, snapshot_hub
from server.wire.protocol import (
    NO_REACH,
    PROTOCOL_VERSION,
    AnyControl,
    ControlAck,
    Health,
    HelloMessage,
    Reach,
    Settings,
    SettingsUpdate,
    TargetInfo,
)

log = logging.getLogger(__name__)


@dataclass
class _Step:
    """One recorded tick and what was in force at it."""

    log_ns: int
    arm: dict[str, Any]
    loop: dict[str, Any] | None
    image: bytes | None
    image_ns: int | None
    estimate: dict[str, Any] | None
    autonomy: dict[str, Any] | None
    reach: dict[str, Any] | None
    settings: dict[str, Any] | None


def _steps(path: Path) -> list[_Step]:
    """The recorded ticks in order, each with the newest frame, estimate, autonomy,
    reach and settings at it (messages of one tick share its log time)."""
    topics = {"/arm", "/loop", "/camera", "/estimate", "/autonomy", "/reach", "/settings"}
    arms: list[tuple[int, dict[str, Any]]] = []
    by_tick: dict[str, dict[int, dict[str, Any]]] = {"/estimate": {}, "/loop": {}, "/autonomy": {}}
    timed: dict[str, list[tuple[int, Any]]] = {"/camera": [], "/reach": [], "/settings": []}
    for m in messages(path, topics=topics):
        if m.topic == "/arm":
            arms.append((m.log_time, m.decoded))
        elif m.topic in by_tick:
            by_tick[m.topic][int(m.decoded["tick"])] = m.decoded
        elif m.topic == "/camera":
            timed["/camera"].append((m.log_time, bytes(m.decoded.data)))
        else:
            timed[m.topic].append((m.log_time, m.decoded))
    pos = dict.fromkeys(timed, 0)
    cur: dict[str, Any] = {}
    steps: list[_Step] = []
    for ns, arm in arms:
        for topic, xs in timed.items():
            while pos[topic] < len(xs) and xs[pos[topic]][0] <= ns:
                cur[topic] = xs[pos[topic]]
                pos[topic] += 1
        tick = int(arm["tick"])
        for topic in ("/estimate", "/autonomy"):
            got = by_tick[topic].get(tick)
            if got is not None:
                cur[topic] = got
        image = cur.get("/camera")
        steps.append(
            _Step(
                log_ns=ns,
                arm=arm,
                loop=by_tick["/loop"].get(tick),
                image=None if image is None else image[1],
                image_ns=None if image is None else image[0],
                estimate=cur.get("/estimate"),
                autonomy=cur.get("/autonomy"),
                reach=cur["/reach"][1] if "/reach" in cur else None,
                settings=cur["/settings"][1] if "/settings" in cur else None,
            )
        )
    return steps


class PlaybackBackend(Listeners):
    """See the module docstring. ``start()`` begins playing; ``done`` is set at the end."""

    def __init__(
        self,
        path: Path,
        *,
        speed: float = 1.0,
        camera_hz: float = 15.0,
        jpeg_quality: int = 80,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (speed > 0 and speed <= 100):
            raise UserError(f"--speed must be in (0, 100], got {speed}")
        self.path = Path(path)
        self.speed = float(speed)
        self._clock = clock
        contents = read_records(self.path)
        meta = contents.metadata.get("grasp", {})
        self._steps = _steps(self.path)
        if not self._steps:
            raise UserError(f"{path} holds no control-loop ticks to play back")
        self.class_names: tuple[str, ...] = tuple(json.loads(meta.get("class_names", "[]")))
        self.targets = [TargetInfo.model_validate(t) for t in json.loads(meta.get("targets", "[]"))]
        if not self.class_names:
            self.class_names = tuple(t.name for t in self.targets)
        self.rate_hz = float(meta.get("rate_hz", 30.0))
        first = next((s.settings for s in self._steps if s.settings), None)
        if first is not None:  # the recorded run folder ("run") is no wire setting
            first = {k: v for k, v in first.items() if k in Settings.model_fields}
        self._settings = Settings.model_validate(
            first or json.loads(meta.get("settings", "null")) or _DEFAULT_SETTINGS
        )
        self.model = meta.get("model")
        self._hub: TelemetryHub[Snapshot] = snapshot_hub(
            camera_hz=camera_hz, jpeg_quality=jpeg_quality
        )
        Listeners.__init__(self)  # observers see a replay as they see a live run
        self.published = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="replay-player", daemon=True)
        self._started_at = clock()
        self.viser_url: str | None = None
        self.viser_port: int | None = None
        self.viser_upstream: str | None = None

    @property
    def label(self) -> str:
        return f"{self.path.name} at {self.speed:g}×"

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)

    def _play(self) -> None:
        t0_ns = self._steps[0].log_ns
        start = self._clock()
        frame: Frame | None = None
        frame_ns: int | None = None
        for i, s in enumerate(self._steps):
            due = start + (s.log_ns - t0_ns) / 1e9 / self.speed
            wait = due - self._clock()
            if wait > 0 and self._stop.wait(wait):
                return
            if self._stop.is_set():
                return
            now = self._clock()
            if s.image is not None and s.image_ns != frame_ns:
                try:
                    rgb = decode_image(s.image)
                except UserError:
                    log.warning("replay: a camera frame of %s cannot be decoded", self.path)
                else:
                    frame_ns = s.image_ns
                    frame = Frame(rgb=rgb, t=now, source="replay", index=i)
            snap = self._snapshot(i, now, s, frame)
            self._hub.publish(snap)
            self.published += 1
            self.notify_tick(snap)
        self.done.set()
        log.info("replay of %s finished (%d ticks)", self.path, self.published)

    def _snapshot(self, i: int, now: float, s: _Step, frame: Frame | None) -> Snapshot:
        a = s.arm
        au = s.autonomy or {"state": "blocked", "reason": "no autonomy recorded"}
        settings = s.settings or self._settings.model_dump()
        lp = s.loop or {}
        tick = Tick(
            index=i,
            t=now,
            frame=frame,
            estimate=None if s.estimate is None else estimate_from_message(s.estimate),
            command=ServoCommand(
                wrist_deg=float(a["wrist_commanded_deg"]),
                gripper_closed=bool(a["gripper_commanded_closed"]),
            ),
            arm=ArmState(
                wrist_deg=float(a["wrist_actual_deg"]),
                wrist_cmd_deg=float(a["wrist_sent_deg"]),
                gripper_closed=bool(a["gripper_actual_closed"]),
                t=now,
                healthy=bool(a["healthy"]),
            ),
            autonomy=AutonomyStatus(
                state=AutonomyState(str(au["state"])),
                suspended_until=None,
                reason=str(au.get("reason") or ""),
                estop=bool(au.get("estop", False)),
            ),
            timings_ms={k: float(v) for k, v in (lp.get("timings_ms") or {}).items()},
            overruns=int(lp.get("overruns", 0)),
            faults=tuple(lp.get("faults") or ()),
            frame_age_s=float("nan") if lp.get("frame_age_s") is None else lp["frame_age_s"],
        )
        reach = Reach.model_validate(s.reach) if s.reach else NO_REACH
        return Snapshot(
            tick=tick,
            class_names=self.class_names,
            threshold=float(settings.get("threshold", 0.5)),
            mode=settings.get("mode", "shared"),
            reach=reach,
        )

    # -- ConsoleBackend ---------------------------------------------------------------------
    @property
    def hub(self) -> TelemetryHub[Snapshot]:
        return self._hub

    def hello(self) -> HelloMessage:
        return HelloMessage(
            type="hello",
            protocol_version=PROTOCOL_VERSION,
            class_names=list(self.class_names),
            targets=self.targets,
            settings=self._settings,
            rate_hz=self.rate_hz,
            viser_url=None,
            camera=True,
            replay=self.label,
        )

    def get_settings(self) -> Settings:
        return self._settings

    async def update_settings(self, update: SettingsUpdate) -> Settings:
        raise UserError(f"this is a replay of {self.label}: its settings are the recorded ones")

    def control(
        self, msg: AnyControl, *, source: str | None = "", at: float | None = None
    ) -> ControlAck:
        return ControlAck(
            type="ack",
            ok=False,
            for_type=msg.type,
            error=f"this is a replay of {self.label}: nothing to control",
        )

    def health(self) -> Health:
        return Health(
            status="ok",
            protocol_version=PROTOCOL_VERSION,
            uptime_s=self._clock() - self._started_at,
            loop_rate_hz=self.rate_hz * self.speed,
            target_rate_hz=self.rate_hz,
            ticks=self.published,
            overruns=0,
            devices_healthy=True,
            faults=[],
            devices="sim",
            model=self.model,
            telemetry_clients=self._hub.telemetry_clients,
            camera_clients=self._hub.camera_clients,
            warnings=[f"replay of {self.label}" + (" (ended)" if self.done.is_set() else "")],
        )


_DEFAULT_SETTINGS = {"threshold": 0.5, "mode": "shared", "suspend_s": 3.0, "model": "bmlp"}
