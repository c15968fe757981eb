"""Build a :class:`~server.runtime.console.Console` from a :class:`~server.settings.ConsoleConfig`:
the devices (simulated arm or real camera and servos), the shipped recognizer from
``models/checkpoints/`` and, when enabled, the Viser 3-D view."""

from __future__ import annotations

import logging
from pathlib import Path

from core.errors import UserError
from models.inference.estimate import Recognizer
from server.control.director import default_targets
from server.runtime.console import Console, RecognizerLoader, RunLoader
from server.settings import ConsoleConfig
from server.wire.protocol import ModelName, TargetInfo

log = logging.getLogger(__name__)


def shipped_run_dir(checkpoints: Path, model: ModelName) -> Path:
    """The run folder of the shipped ``model``; ``UserError`` when it is not installed."""
    run_dir = Path(checkpoints) / model
    if not (run_dir.is_dir() and any(run_dir.iterdir())):
        raise UserError(
            f"no trained {model} model in {run_dir}: the shipped checkpoints are missing; "
            f"train one (grasp train) or pass --checkpoints FOLDER"
        )
    return run_dir


def recognizer_loader(config: ConsoleConfig) -> RecognizerLoader:
    """Loads the shipped recognizer for a model name (``UserError`` when missing)."""

    def load(model: ModelName) -> Recognizer:
        from models.inference.recognizer import load_recognizer

        run_dir = shipped_run_dir(config.checkpoints, model)
        log.info("loading %s recognizer from %s", model, run_dir)
        rec: Recognizer = load_recognizer(
            run_dir, seed=config.seed, runtime=config.backbone_runtime
        )
        return rec

    return load


def run_loader(config: ConsoleConfig) -> RunLoader:
    """Loads the recognizer of a run folder under ``config.runs_dir`` by its name
    (``UserError`` naming what is wrong: see :func:`server.runtime.runs.run_dir`)."""

    def load(name: str) -> Recognizer:
        from models.inference.recognizer import load_recognizer
        from server.runtime.runs import run_dir

        path = run_dir(config.runs_dir, name)
        log.info("loading the recognizer of run %s from %s", name, path)
        rec: Recognizer = load_recognizer(path, seed=config.seed, runtime=config.backbone_runtime)
        return rec

    return load


def build_console(config: ConsoleConfig, *, require_model: bool = True) -> Console:
    """Devices (sim or real), the shipped recognizer and the Viser view, from config.

    ``require_model`` False runs without a recognizer when the shipped model is missing
    (benchmarks of the transport path); otherwise a missing model is a ``UserError``.
    """
    from server.control.devices import build_devices

    loader = recognizer_loader(config)
    recognizer: Recognizer | None
    try:
        recognizer = loader(config.model)  # fails early, before any device is opened
    except UserError:
        if require_model:
            raise
        log.warning("no shipped %s model: running without a recognizer", config.model)
        recognizer = None
    targets = default_targets()
    devices = build_devices(config.devices)
    targets = [
        TargetInfo(
            index=t.index,
            name=t.name,
            grasp_angle_deg=devices.grasp_angles.get(t.index, t.grasp_angle_deg),
        )
        for t in targets
    ]
    slots: list[int] | None = None
    if devices.sim_arm is not None:
        perm = list(config.devices.sim.permutation)
        slots = [perm.index(t.index) for t in targets]
    console = Console(
        config,
        camera=devices.camera,
        bus=devices.bus,
        recognizer=recognizer,
        load_recognizer=loader,
        load_run=run_loader(config),
        targets=targets,
        arm=devices.sim_arm,
        slot_of_target=slots,
    )
    if config.viser:
        from server.view3d.viser_view import console_view

        director = console.director
        console.add_view(
            console_view(
                console.hub, config, director.forearm_pose if director is not None else None
            )
        )
    return console
