"""A console on small fake devices, served by a real uvicorn on 127.0.0.1."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from core.errors import UserError
from core.frame import Frame
from hardware.base import ArmState, Camera, ServoBus, ServoCommand
from models.inference.estimate import Estimate
from server.app import ServerThread, create_app
from server.auth.service import Auth
from server.runtime.console import Console
from server.settings import ConsoleConfig
from server.wire.protocol import TargetInfo
from tests.server.auth.helpers import bearer, login_token, make_auth

TARGETS = [
    TargetInfo(index=0, name="bottle", grasp_angle_deg=0.0),
    TargetInfo(index=1, name="box", grasp_angle_deg=90.0),
    TargetInfo(index=2, name="mug", grasp_angle_deg=45.0),
]


class FakeCamera(Camera):
    def __init__(self, size: int = 32) -> None:
        self.size = size
        self.index = 0
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def close(self) -> None:
        self.connected = False

    def read(self) -> Frame:
        self.index += 1
        rgb = np.full((self.size, self.size, 3), self.index % 256, np.uint8)
        return Frame(rgb=rgb, t=time.monotonic(), source="fake", index=self.index)


class FakeBus(ServoBus):
    def __init__(self) -> None:
        self.applied: list[ServoCommand] = []
        self.wrist = 0.0

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def apply(self, cmd: ServoCommand) -> ArmState:
        self.applied.append(cmd)
        self.wrist += 0.5 * (cmd.wrist_deg - self.wrist)
        return self.state(cmd)

    def state(self, cmd: ServoCommand | None = None) -> ArmState:
        c = cmd.wrist_deg if cmd else self.wrist
        closed = cmd.gripper_closed if cmd else False
        return ArmState(self.wrist, c, closed, time.monotonic())


class FakeRecognizer:
    """Always predicts ``target`` with calibrated probability ``p``."""

    def __init__(
        self, names: tuple[str, ...], *, model: str = "bmlp", target: int = 1, p: float = 0.3
    ) -> None:
        self._names = names
        self._model = model
        self.target = target
        self.p = p
        self.resets = 0
        self.steps = 0

    @property
    def class_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def model_name(self) -> str:
        return self._model

    def reset(self) -> None:
        self.resets += 1

    def step(self, frame: Frame) -> Estimate:
        self.steps += 1
        k = len(self._names)
        probs = [0.1 / (k - 1)] * k
        probs[self.target] = 0.9
        return Estimate(
            probs=tuple(probs),
            target=self.target,
            target_name=self._names[self.target],
            entropy=0.5,
            mutual_info=0.1,
            data_uncertainty=0.05,
            p_calibrated=self.p,
            model=self._model,
            frame_index=frame.index,
            latency_ms={"total": 0.1},
        )


class FakeArm:
    def __init__(self) -> None:
        self.reaches: list[Any] = []
        self.active = threading.Event()

    def start_reach(self, trajectory: Any) -> None:
        self.reaches.append(trajectory)
        self.active.set()

    @property
    def reach_active(self) -> bool:
        return self.active.is_set()


class Served:
    """A running console; ``http`` and ``headers`` are logged in as ``user``."""

    def __init__(
        self, console: Console, server: ServerThread, arm: FakeArm, auth: Auth, user: str
    ) -> None:
        self.console = console
        self.server = server
        self.arm = arm
        self.auth = auth
        self.user = user
        self.token = login_token(auth, user)
        self.headers = bearer(self.token)
        self.http = httpx.Client(headers=self.headers, timeout=30)
        self.loaded: list[str] = []

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def ws(self) -> str:
        return self.server.url.replace("http://", "ws://")


def make_console(
    *,
    names: tuple[str, ...] = ("bottle", "box", "mug"),
    loader: Callable[[str], Any] | None = None,
    load_run: Callable[[str], Any] | None = None,
    **config: Any,
) -> tuple[Console, FakeArm]:
    cfg = ConsoleConfig(viser=False, **{"rate_hz": 60.0, **config})
    arm = FakeArm()
    targets = [TargetInfo(index=i, name=n, grasp_angle_deg=0.0) for i, n in enumerate(names)]
    if len(names) == 3:
        targets = TARGETS

    def default_loader(model: str) -> Any:
        if model == "bgru":
            return FakeRecognizer(names, model="bgru")
        raise UserError(f"no trained {model} model")

    console = Console(
        cfg,
        camera=FakeCamera(),
        bus=FakeBus(),
        recognizer=FakeRecognizer(names),
        load_recognizer=loader or default_loader,  # type: ignore[arg-type]
        targets=targets,
        arm=arm,
        trajectory=lambda slot, rng: ("reach", slot),
        load_run=load_run,
    )
    return console, arm


@pytest.fixture
def serve(tmp_path: Any) -> Iterator[Callable[..., Served]]:
    """Starts a console; its clients log in as ``user`` (an operator by default)."""
    started: list[Served] = []

    def start(web_dist: Any = None, user: str = "op", **kw: Any) -> Served:
        console, arm = make_console(**kw)
        auth = make_auth(tmp_path / f"db{len(started)}")
        server = ServerThread(
            create_app(console, auth=auth, web_dist=web_dist), host="127.0.0.1", port=0
        )
        console.start()
        server.start()
        s = Served(console, server, arm, auth, user)
        started.append(s)
        return s

    yield start
    for s in started:
        s.http.close()
        s.server.stop()
        s.console.stop()
        s.auth.close()
