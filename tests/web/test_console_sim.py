"""The operator page on the simulated arm: the real console on MuJoCo (rendered forearm
camera, simulated servos, human-like reaches), driven from headless Chromium.

Recognition is a stand-in that names the object the simulated user reaches for, so
no trained model is needed; everything else is the product's code.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from core.frame import Frame
from models.inference.estimate import Estimate
from tests.server.auth.helpers import browser_login, login_token, make_auth

pytestmark = pytest.mark.e2e

TIMEOUT_MS = 20_000


class OracleRecognizer:
    """Predicts the class of the object in the arm's current reach, with probability p."""

    def __init__(self, arm: Any, class_names: tuple[str, ...], p: float = 0.9) -> None:
        self.arm = arm
        self.names = class_names
        self.p = p

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.names

    @property
    def model_name(self) -> str:
        return "bmlp"

    def reset(self) -> None:
        pass

    def step(self, frame: Frame) -> Estimate:
        from hardware.sim_arm import slot_class

        slot = self.arm.reach_target_slot
        target = 0 if slot is None else max(0, slot_class(self.arm.config, slot))
        k = len(self.names)
        probs = [(1.0 - self.p) / (k - 1)] * k
        probs[target] = self.p
        return Estimate(
            probs=tuple(probs),
            target=target,
            target_name=self.names[target],
            entropy=0.4,
            mutual_info=0.1,
            data_uncertainty=0.2,
            p_calibrated=self.p,
            model="bmlp",
            frame_index=frame.index,
        )


@contextlib.contextmanager
def sim_console(web_dist: Path, db_dir: Path) -> Iterator[tuple[Any, str, str]]:
    """The console on the simulated arm; yields (console, url, an operator's token)."""
    try:
        from hardware.config import SimArmConfig
        from hardware.sim_arm import SimArm
    except ImportError as e:  # the simulated arm is part of the product; say what broke
        pytest.fail(f"simulated arm unavailable: {e}")
    from server.app import ServerThread, create_app
    from server.control.director import default_targets
    from server.runtime.console import Console
    from server.settings import ConsoleConfig

    sim_cfg = SimArmConfig(width=96, height=96, permutation=(3, 1, 0, 2))
    cfg = ConsoleConfig.model_validate(
        {"viser": False, "rate_hz": 30.0, "devices": {"sim": sim_cfg}}
    )
    arm = SimArm(sim_cfg)
    targets = default_targets()
    names = tuple(t.name for t in targets)

    def load(model: str) -> OracleRecognizer:
        raise UserError(f"no trained {model} model in this test")

    perm = list(sim_cfg.permutation)
    console = Console(
        cfg,
        camera=arm.camera,
        bus=arm.bus,
        recognizer=OracleRecognizer(arm, names),
        load_recognizer=load,
        targets=targets,
        arm=arm,
        slot_of_target=[perm.index(t.index) for t in targets],
    )
    auth = make_auth(db_dir)
    server = ServerThread(
        create_app(console, auth=auth, web_dist=web_dist), host="127.0.0.1", port=0
    )
    console.start(timeout=60)
    server.start()
    try:
        yield console, server.url, login_token(auth, "op")
    finally:
        server.stop()
        console.stop()
        auth.close()


def test_reach_on_the_simulated_arm(
    page: Any, web_dist: Path, artifacts: Path, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    with sim_console(web_dist, tmp_path) as (console, url, token):
        target = console.targets[1]
        browser_login(page, url, token)
        page.goto(url + "/")
        tid = page.get_by_test_id
        expect(tid("conn-telemetry")).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
        expect(tid("conn-control")).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
        expect(tid("target-btn-1")).to_contain_text(target.name, timeout=TIMEOUT_MS)
        # The rendered forearm camera arrives as JPEG frames.
        page.wait_for_function(
            "() => Number(document.querySelector('[data-testid=camera-view]').dataset.frames) > 3",
            timeout=TIMEOUT_MS,
        )
        assert page.evaluate(
            "() => { const c = document.querySelector('[data-testid=camera-view]');"
            " return [c.width, c.height]; }"
        ) == [96, 96]

        page.keyboard.press("2")
        expect(tid("activity")).to_contain_text(f"reaching for {target.name}", timeout=TIMEOUT_MS)
        expect(tid("predicted-target")).to_have_text(target.name, timeout=TIMEOUT_MS)
        expect(tid("autonomy-state")).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
        # The simulated wrist servo turns to the object's grasp angle.
        page.wait_for_function(
            "a => Math.abs(Number(document.querySelector('[data-testid=wrist-actual]')"
            ".dataset.deg) - a) < 2",
            arg=target.grasp_angle_deg,
            timeout=TIMEOUT_MS,
        )
        page.screenshot(path=str(artifacts / "console-sim.png"), full_page=True)

        # Space closes the simulated gripper.
        page.keyboard.press("Space")
        expect(tid("gripper-state")).to_have_attribute("data-state", "closed", timeout=TIMEOUT_MS)
