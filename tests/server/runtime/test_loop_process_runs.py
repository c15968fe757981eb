"""A run folder's recognizer in the loop process (how ``grasp serve`` runs): the switch
goes through the pipe, a bad name changes nothing, and a restarted loop process gets the
run back before it runs."""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import threading
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from server.runtime.loop_process import build_loop_process
from server.settings import load_config

REPO = Path(__file__).resolve().parents[3]
CHECKPOINTS = REPO / "models" / "checkpoints"


@pytest.mark.slow
def test_the_loop_process_switches_to_a_run_and_keeps_it_across_a_restart(
    tmp_path: Path,
) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(CHECKPOINTS / "bmlp", runs / "bmlp-lab")
    config = load_config(
        None,
        {
            "devices": "sim",
            "viser": False,
            "port": 0,
            "checkpoints": CHECKPOINTS,
            "runs_dir": runs,
        },
    )
    lp = build_loop_process(config)
    up = threading.Event()

    def on_loop(event: str, data: dict[str, Any]) -> None:
        if event == "up":
            up.set()

    lp.loop_listeners.append(on_loop)
    lp.start()
    try:
        assert lp.run is None
        got = asyncio.run(lp.select_run("bmlp-lab"))
        assert got.model == "bmlp" and lp.run == "bmlp-lab"
        with pytest.raises(UserError, match="no run 'missing'"):
            asyncio.run(lp.select_run("missing"))
        assert lp.run == "bmlp-lab"

        old = lp.loop_pid
        assert old is not None
        os.kill(old, signal.SIGKILL)
        assert up.wait(180), "the loop process was not restarted"
        assert lp.loop_pid != old and lp.run == "bmlp-lab"

        back = asyncio.run(lp.select_run(None))  # the shipped model again
        assert back.model == "bmlp" and lp.run is None
    finally:
        lp.stop()
