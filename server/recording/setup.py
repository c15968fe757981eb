"""Wiring a :class:`ConsoleRecording` into a running console (``grasp serve``)."""

from __future__ import annotations

import json
import logging
from typing import Any

from server.recording.recorder import ConsoleRecording

log = logging.getLogger(__name__)


def _pose_of(console: Any) -> Any:
    if hasattr(console, "forearm_pose"):  # server.runtime.loop_process.LoopProcess
        return console.forearm_pose
    director = getattr(console, "director", None)  # server.runtime.console.Console
    return director.forearm_pose if director is not None else None


def settings_with_run(console: Any) -> dict[str, Any]:
    """The settings in force and the run folder the recognizer comes from (``run``, None
    for the shipped model): what ``/settings`` records, so a switch of run is in the file."""
    return {**console.get_settings().model_dump(), "run": getattr(console, "run", None)}


def build_recording(
    console: Any, config: Any, *, study: Any = None, auth: Any = None
) -> ConsoleRecording:
    """A recording of ``console`` into ``config.recordings_dir``: every study session of
    ``study``, free runs when ``config.record``; lease changes of ``auth``."""
    scene = None
    if config.devices.kind == "sim":
        from server.recording.scene import scene_update

        scene = scene_update(config.devices.sim.permutation, undefined=config.devices.sim.undefined)

    def metadata() -> dict[str, str]:
        rec = getattr(console, "recognizer", None)
        model = getattr(console, "model", None) or (
            rec.model_name if rec is not None else config.model
        )
        return {
            "model": str(model),
            "checkpoints": str(config.checkpoints),
            "seed": str(config.seed),
            "rate_hz": str(config.rate_hz),
            "devices": config.devices,
            "camera_format": config.record_camera,
            "class_names": json.dumps(list(getattr(console, "class_names", ()))),
            "targets": json.dumps([t.model_dump() for t in getattr(console, "targets", [])]),
            "settings": console.get_settings().model_dump_json(),
        }

    rec = ConsoleRecording(
        config.recordings_dir,
        pose_of=_pose_of(console),
        settings_of=lambda: settings_with_run(console),
        scene=scene,
        metadata=metadata,
        camera_format=config.record_camera,
        jpeg_quality=config.jpeg_quality,
        free_run=config.record,
        link=study.link_recording if study is not None else None,
        note=(lambda _sid, data: study.record("recording", data)) if study is not None else None,
    )
    rec.attach(console)
    if study is not None:
        study.event_listeners.append(rec.on_study_event)
    if auth is not None:
        auth.lease.add_listener(rec.on_lease)
    return rec
