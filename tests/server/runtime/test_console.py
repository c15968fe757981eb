"""The console built from config on the simulated arm (MuJoCo render, no recognizer)."""

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect

from core.errors import UserError
from server.app import ServerThread, create_app
from server.runtime.assembly import build_console, shipped_run_dir
from server.settings import load_config
from server.wire.protocol import TelemetryMessage
from tests.server.auth.helpers import bearer, login_token, make_auth


def test_shipped_run_dir_says_what_is_missing(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no trained bgru model"):
        shipped_run_dir(tmp_path, "bgru")
    (tmp_path / "bgru").mkdir()
    with pytest.raises(UserError):
        shipped_run_dir(tmp_path, "bgru")  # empty folder
    (tmp_path / "bgru" / "config.json").write_text("{}")
    assert shipped_run_dir(tmp_path, "bgru") == tmp_path / "bgru"


def test_build_console_requires_the_model_by_default(tmp_path: Path) -> None:
    cfg = load_config(None, {"checkpoints": tmp_path, "viser": False})
    with pytest.raises(UserError, match="shipped checkpoints are missing"):
        build_console(cfg)


@pytest.mark.slow
def test_sim_console_performs_a_reach(tmp_path: Path) -> None:
    cfg = load_config(None, {"checkpoints": tmp_path, "viser": False, "port": 0})
    console = build_console(cfg, require_model=False)
    auth = make_auth(tmp_path / "db")
    headers = bearer(login_token(auth, "op"))
    server = ServerThread(create_app(console, auth=auth), port=0)
    try:
        console.start()
        server.start()
        url = server.url.replace("http://", "ws://")

        async def main() -> list[TelemetryMessage]:
            async with (
                connect(f"{url}/ws/telemetry", max_queue=None, additional_headers=headers) as tel,
                connect(f"{url}/ws/control", additional_headers=headers) as ctl,
            ):
                hello = json.loads(await tel.recv())
                assert [t["name"] for t in hello["targets"]][:2] == ["bottle", "box"]
                await ctl.send(json.dumps({"type": "select_target", "target": 1}))
                assert json.loads(await ctl.recv())["ok"]
                msgs: list[TelemetryMessage] = []
                for _ in range(900):
                    m = TelemetryMessage.model_validate_json(await tel.recv())
                    msgs.append(m)
                    if any(x.reach.active for x in msgs) and not m.reach.active:
                        break
                return msgs

        msgs = asyncio.run(main())
    finally:
        server.stop()
        console.stop()
        auth.close()
    active = [m for m in msgs if m.reach.active]
    assert active and all(m.reach.target_name == "box" for m in active)
    assert not msgs[-1].reach.active  # the reach ended
    ids = [m.frame_id for m in active if m.frame_id is not None]
    assert len(set(ids)) > 5  # rendered frames kept coming during the reach
    assert all(m.devices_healthy for m in active)


class _GridBackbone:
    """Small deterministic feature extractor (per-channel means of a 2×2 grid)."""

    id = "grid-backbone"
    input_size = 32
    feature_dim = 12

    def features(self, rgb_batch: np.ndarray) -> np.ndarray:
        rgb = rgb_batch[None] if rgb_batch.ndim == 3 else rgb_batch
        n, h, w, _ = rgb.shape
        g = rgb[:, : h // 2 * 2, : w // 2 * 2].reshape(n, 2, h // 2, 2, w // 2, 3)
        return (g.mean(axis=(2, 4)).reshape(n, 12) / 255.0).astype(np.float32)

    def timed_features(self, rgb: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        return self.features(rgb), {"preprocess": 0.0, "backbone": 0.0}


def _make_run(run_dir: Path, kind: str, names: tuple[str, ...]) -> Path:
    import torch

    from models.inference.calibration import Calibrator
    from models.inference.checkpoint import RunConfig, save_calibrator, save_run
    from models.inference.heads import HeadSpec, build_head

    spec = HeadSpec(kind, in_dim=12, num_classes=len(names), hidden=16)
    cfg = RunConfig(
        head=spec,
        class_names=names,
        feature_dim=12,
        backbone_id="grid-backbone",
        input_size=32,
    )
    torch.manual_seed(0)
    save_run(run_dir, cfg, build_head(spec))
    save_calibrator(run_dir, Calibrator())
    return run_dir


@pytest.mark.slow
def test_sim_console_with_bayesian_recognizers_and_model_switch(tmp_path: Path) -> None:
    """The real recognizer (untrained heads, small backbone) on the rendered camera:
    telemetry carries its uncertainty measures and PUT model=bgru swaps the head."""
    import httpx

    from models.inference.recognizer import load_recognizer
    from server.control.devices import build_devices
    from server.control.director import default_targets
    from server.runtime.console import Console

    targets = default_targets()
    names = tuple(t.name for t in targets)
    runs = {k: _make_run(tmp_path / k, k, names) for k in ("bmlp", "bgru")}

    def loader(model: str) -> Any:
        return load_recognizer(runs[model], backbone=_GridBackbone(), T=20, seed=0)

    cfg = load_config(None, {"viser": False, "checkpoints": tmp_path})
    devices = build_devices(cfg.devices)
    console = Console(
        cfg,
        camera=devices.camera,
        bus=devices.bus,
        recognizer=loader("bmlp"),
        load_recognizer=loader,  # type: ignore[arg-type]
        targets=targets,
        arm=devices.sim_arm,
    )
    auth = make_auth(tmp_path / "db")
    headers = bearer(login_token(auth, "op"))
    server = ServerThread(create_app(console, auth=auth), port=0)
    try:
        console.start()
        server.start()
        url = server.url.replace("http://", "ws://")

        async def models_seen(n: int) -> list[TelemetryMessage]:
            async with connect(
                f"{url}/ws/telemetry", max_queue=None, additional_headers=headers
            ) as tel:
                await tel.recv()
                out = []
                while len(out) < n:
                    m = TelemetryMessage.model_validate_json(await tel.recv())
                    if m.p_calibrated is not None:
                        out.append(m)
                return out

        first = asyncio.run(models_seen(5))
        r = httpx.put(
            f"{server.url}/api/settings", json={"model": "bgru"}, timeout=30, headers=headers
        )
        assert r.status_code == 200, r.text
        later = asyncio.run(models_seen(40))
    finally:
        server.stop()
        console.stop()
        auth.close()
    m = first[-1]
    assert m.model == "bmlp" and m.probs is not None and len(m.probs) == 4
    assert abs(sum(m.probs) - 1.0) < 1e-4
    assert m.entropy is not None and m.entropy >= 0 and m.mutual_info is not None
    assert 0.0 <= (m.p_calibrated or 0.0) <= 1.0
    assert later[-1].model == "bgru"


def test_the_consoles_autonomy_reasons_name_the_object() -> None:
    """What the recording's /autonomy and replay carry reads as the page does."""
    from tests.server.conftest import make_console

    console, _arm = make_console()
    console.recognizer.p = 0.9  # confident: autonomy acts
    try:
        target = console.targets[console.recognizer.target]
        name, angle = target.name, target.grasp_angle_deg
        reasons = []
        for _ in range(5):  # the first ticks connect the devices
            console.loop.run_once()
            reasons.append(console.unit.status.reason)
        assert f"rotating to {angle:g}° for the {name}" in reasons, reasons
    finally:
        console.loop.close_devices()
