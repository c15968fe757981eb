"""The run picker of the console page's settings panel, in a real headless Chromium: it
lists the run folders under ``runs_dir``, switching to one changes the recognizer (audited),
and a refusal is shown with the reason while the picker shows the run still in force."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from server.app import ServerThread, create_app
from server.runtime.console import Console
from server.runtime.runs import run_dir
from server.settings import ConsoleConfig
from tests.server.auth.helpers import browser_login, login_token, make_auth
from tests.web.stand_ins import TARGETS, DemoArm, DemoRecognizer, LaggingBus, SyntheticCamera

pytestmark = pytest.mark.e2e
TIMEOUT_MS = 15_000
REPO = Path(__file__).resolve().parents[2]


def test_the_run_picker_lists_and_switches_runs(page: Any, web_dist: Path, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    runs = tmp_path / "runs"
    shutil.copytree(REPO / "models" / "checkpoints" / "bmlp", runs / "bmlp-lab")
    shutil.copytree(REPO / "models" / "checkpoints" / "bmlp", runs / "bmlp-broken")
    arm = DemoArm(reach_s=1.0)
    loaded: list[str] = []

    def load_run(name: str) -> DemoRecognizer:
        run_dir(runs, name)  # the real name checks
        if name == "bmlp-broken":
            raise UserError("run 'bmlp-broken' cannot be loaded: its head.pt is unreadable")
        loaded.append(name)
        return DemoRecognizer(arm)

    def load(model: str) -> DemoRecognizer:
        raise UserError(f"no trained {model} model")

    console = Console(
        ConsoleConfig.model_validate({"viser": False, "rate_hz": 30.0, "runs_dir": str(runs)}),
        camera=SyntheticCamera(),
        bus=LaggingBus(),
        recognizer=DemoRecognizer(arm, p=0.8),
        load_recognizer=load,
        targets=TARGETS,
        arm=arm,
        trajectory=lambda slot, rng: slot,
        load_run=load_run,
    )
    auth = make_auth(tmp_path / "db")
    server = ServerThread(create_app(console, auth=auth, web_dist=web_dist), host="127.0.0.1")
    console.start()
    server.start()
    try:
        browser_login(page, server.url, login_token(auth, "op"))
        page.goto(server.url + "/")
        picker = page.get_by_test_id("run-select")
        expect(picker.locator("option")).to_have_count(3, timeout=TIMEOUT_MS)
        expect(picker).to_have_value("")
        assert picker.locator("option").all_inner_texts() == [
            "shipped",
            "bmlp-broken (bmlp)",
            "bmlp-lab (bmlp)",
        ]

        picker.select_option("bmlp-lab")
        expect(page.get_by_test_id("settings-status")).to_contain_text(
            "running bmlp-lab", timeout=TIMEOUT_MS
        )
        assert console.run == "bmlp-lab" and loaded == ["bmlp-lab"]
        expect(picker).to_have_value("bmlp-lab")

        picker.select_option("bmlp-broken")
        expect(page.get_by_test_id("settings-status")).to_contain_text(
            "not switched: run 'bmlp-broken' cannot be loaded", timeout=TIMEOUT_MS
        )
        expect(picker).to_have_value("bmlp-lab", timeout=TIMEOUT_MS)  # still in force
        assert console.run == "bmlp-lab"
    finally:
        server.stop()
        console.stop()
    switches = auth.audit.entries(action="model.switch")
    auth.close()
    assert [e.detail["run"] for e in switches] == [{"from": None, "to": "bmlp-lab"}]
