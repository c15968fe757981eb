"""Deterministic stand-ins for the devices and the recognizer, for driving the real
console (``server.runtime.console.Console`` behind ``server.app.create_app``) from a browser
without MuJoCo or trained models.

* :class:`SyntheticCamera` draws a small moving scene on every read.
* :class:`LaggingBus` moves the wrist halfway to the command each tick.
* :class:`DemoArm` plays a reach for a fixed time; :class:`DemoRecognizer` predicts
  the object being reached for with a fixed calibrated probability, and its
  uncertainty measures wander with time so the traces move.
* :class:`StubViser` serves a placeholder page on its own port, as Viser does.
"""

from __future__ import annotations

import http.server
import math
import threading
import time
from typing import Any

import cv2
import numpy as np

from core.frame import Frame
from hardware.base import ArmState, Camera, ServoBus, ServoCommand
from models.inference.estimate import Estimate
from server.view3d.viser_view import CAMERA_PRESETS
from server.wire.protocol import TargetInfo

TARGETS = [
    TargetInfo(index=0, name="mug", grasp_angle_deg=-60.0),
    TargetInfo(index=1, name="bottle", grasp_angle_deg=-20.0),
    TargetInfo(index=2, name="box", grasp_angle_deg=30.0),
    TargetInfo(index=3, name="ball", grasp_angle_deg=70.0),
]
CLASS_NAMES = tuple(t.name for t in TARGETS)


class SyntheticCamera(Camera):
    def __init__(self, width: int = 160, height: int = 120) -> None:
        self.width, self.height = width, height
        self.index = 0
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def close(self) -> None:
        self.connected = False

    def read(self) -> Frame:
        self.index += 1
        t = time.monotonic()
        img = np.full((self.height, self.width, 3), 40, np.uint8)
        img[:, :, 0] = np.linspace(40, 150, self.width, dtype=np.uint8)[None, :]
        x = int(self.width / 2 + self.width / 3 * math.sin(t))
        cv2.circle(img, (x, self.height // 2), self.height // 6, (90, 200, 120), -1)
        return Frame(rgb=img, t=t, source="synthetic", index=self.index)


class LaggingBus(ServoBus):
    def __init__(self) -> None:
        self.wrist = 0.0
        self.closed = False

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def apply(self, cmd: ServoCommand) -> ArmState:
        self.wrist += 0.5 * (cmd.wrist_deg - self.wrist)
        self.closed = cmd.gripper_closed
        return ArmState(self.wrist, cmd.wrist_deg, self.closed, time.monotonic())

    def state(self) -> ArmState:
        return ArmState(self.wrist, self.wrist, self.closed, time.monotonic())


class DemoArm:
    """The simulated user: ``start_reach(slot)`` reaches for ``reach_s`` seconds."""

    def __init__(self, reach_s: float = 1.0) -> None:
        self.reach_s = reach_s
        self.target = 2
        self._until = 0.0
        self.reaches: list[int] = []

    def start_reach(self, trajectory: Any) -> None:
        self.target = int(trajectory)
        self.reaches.append(self.target)
        self._until = time.monotonic() + self.reach_s

    @property
    def reach_active(self) -> bool:
        return time.monotonic() < self._until


class DemoRecognizer:
    def __init__(self, arm: DemoArm, *, p: float = 0.8, model: str = "bmlp") -> None:
        self.arm = arm
        self.p = p
        self._model = model

    @property
    def class_names(self) -> tuple[str, ...]:
        return CLASS_NAMES

    @property
    def model_name(self) -> str:
        return self._model

    def reset(self) -> None:
        pass

    def step(self, frame: Frame) -> Estimate:
        t = frame.t
        k = len(CLASS_NAMES)
        main = 0.55 + 0.1 * math.sin(t)
        probs = [(1.0 - main) / (k - 1)] * k
        probs[self.arm.target] = main
        return Estimate(
            probs=tuple(probs),
            target=self.arm.target,
            target_name=CLASS_NAMES[self.arm.target],
            entropy=-sum(p * math.log(p) for p in probs),
            mutual_info=0.15 + 0.05 * math.sin(2.0 * t),
            data_uncertainty=0.3 + 0.1 * math.cos(t),
            p_calibrated=self.p,
            model=self._model,
            frame_index=frame.index,
            latency_ms={"total": 1.0},
        )


class StubViser:
    """A page on its own port, started and stopped with the console like the 3-D view,
    with the real view's camera presets."""

    camera_presets = CAMERA_PRESETS

    def __init__(
        self, page: bytes = b"<!doctype html><title>3-D view</title><body>scene</body>"
    ) -> None:
        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.send_header("Content-Length", str(len(page)))
                self.end_headers()
                self.wfile.write(page)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}/"

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()
