"""The channels of a console recording: topic, schema and what each message holds.

Foxglove's well-known schemas (protobuf, from ``foxglove-sdk``) carry what Foxglove's own
panels understand: the camera (``foxglove.CompressedImage``), the arm's pose
(``foxglove.FrameTransforms``) and the table with its objects (``foxglove.SceneUpdate``).
Everything the console itself knows goes on JSON channels with a JSON schema each, so
Foxglove's plot and raw-message panels read them too. docs/recording.md lists every
channel with its rate; :data:`CHANNELS` is that list in code (a test checks they agree).

The builders here are pure functions of a published :class:`~server.runtime.telemetry.Snapshot`
(or an event) and run on the recording's writer thread, never on the control loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.inference.estimate import Estimate
from server.runtime.telemetry import Snapshot

#: Log times are wall-clock nanoseconds (what Foxglove shows); the console's ticks carry
#: the monotonic clock, so a recording converts with one offset taken when it starts.


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema: str  # schema name as written into the file
    rate: str  # when a message is written (docs/recording.md repeats it)


def _num(nullable: bool = True) -> dict[str, Any]:
    return {"type": ["number", "null"]} if nullable else {"type": "number"}


def _obj(props: Mapping[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": dict(props)}


_STR = {"type": ["string", "null"]}
_INT = {"type": ["integer", "null"]}
_BOOL = {"type": "boolean"}
_NUMS = {"type": "array", "items": {"type": "number"}}

#: JSON schemas of the console's own channels, by topic.
JSON_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/estimate": (
        "grasp.Estimate",
        _obj(
            {
                "tick": {"type": "integer"},
                "frame_id": _INT,
                "trial": {"type": "integer"},
                "trial_step": {"type": "integer"},
                "model": {"type": "string"},
                "probs": _NUMS,
                "target": {"type": "integer"},
                "target_name": {"type": "string"},
                "entropy": _num(),
                "mutual_info": _num(),
                "data_uncertainty": _num(),
                "p_calibrated": _num(),
                "feature_distance": _num(),
                "in_distribution": _BOOL,
                "latency_ms": {"type": "object", "additionalProperties": {"type": "number"}},
            },
            "Recognizer estimate of one new frame",
        ),
    ),
    "/arm": (
        "grasp.Arm",
        _obj(
            {
                "tick": {"type": "integer"},
                "wrist_commanded_deg": _num(False),
                "wrist_sent_deg": _num(False),
                "wrist_actual_deg": _num(False),
                "gripper_commanded_closed": _BOOL,
                "gripper_actual_closed": _BOOL,
                "healthy": _BOOL,
            },
            "Wrist and gripper: command of the wrist control unit, what the bus sent, reading",
        ),
    ),
    "/autonomy": (
        "grasp.Autonomy",
        _obj(
            {
                "tick": {"type": "integer"},
                "state": {"type": "string"},
                "reason": _STR,
                "suspended_until": _num(),
                "estop": _BOOL,
                "threshold": _num(False),
                "mode": {"type": "string"},
            },
            "Autonomy state and why, with θ and the mode in force",
        ),
    ),
    "/loop": (
        "grasp.Loop",
        _obj(
            {
                "tick": {"type": "integer"},
                "timings_ms": {"type": "object", "additionalProperties": {"type": "number"}},
                "overruns": {"type": "integer"},
                "faults": {"type": "array", "items": {"type": "string"}},
                "frame_age_s": _num(),
            },
            "Control-loop tick: section timings, overruns, faults",
        ),
    ),
    "/reach": (
        "grasp.Reach",
        _obj(
            {
                "active": _BOOL,
                "target": _INT,
                "target_name": _STR,
                "run_position": _INT,
                "run_length": _INT,
            },
            "The simulated user's reach (demo)",
        ),
    ),
    "/input": (
        "grasp.Input",
        _obj(
            {
                "type": {"type": "string"},
                "key": _STR,
                "source": _STR,
                "message": {"type": "object"},
            },
            "One operator control message and the connection it came from",
        ),
    ),
    "/lease": (
        "grasp.Lease",
        _obj(
            {"action": {"type": "string"}, "by": _STR, "holder": _STR, "pending": _STR},
            "Control lease change",
        ),
    ),
    "/settings": (
        "grasp.Settings",
        _obj(
            {
                "threshold": _num(False),
                "mode": {"type": "string"},
                "model": {"type": "string"},
                "suspend_s": _num(False),
                "hysteresis": _num(False),
                "dwell_frames": {"type": "integer"},
                "run": _STR,
            },
            "Console settings in force (at the start and on each change), with the run "
            "folder the recognizer comes from (null: the shipped model)",
        ),
    ),
    "/study": (
        "grasp.StudyEvent",
        _obj(
            {
                "session_id": {"type": "integer"},
                "kind": {"type": "string"},
                "t": _num(False),
                "data": {"type": "object"},
            },
            "Study session event: start, mark, counting_error, undo, note, stop, resume",
        ),
    ),
    "/recording": (
        "grasp.RecordingStatus",
        _obj(
            {
                "dropped": {"type": "integer"},
                "queued": {"type": "integer"},
                "ticks": {"type": "integer"},
                "tick_gaps": {"type": "integer"},
            },
            "The recorder's own health: items dropped (queue full), ticks never received",
        ),
    ),
}

CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec("/camera", "foxglove.CompressedImage", "each new camera frame (30 Hz in the demo)"),
    ChannelSpec("/estimate", "grasp.Estimate", "each new estimate (one per new frame)"),
    ChannelSpec("/arm", "grasp.Arm", "every control-loop tick (30 Hz)"),
    ChannelSpec(
        "/autonomy",
        "grasp.Autonomy",
        "first tick, then on each change (the reason names p̂: most ticks while holding)",
    ),
    ChannelSpec("/loop", "grasp.Loop", "every control-loop tick (30 Hz)"),
    ChannelSpec("/reach", "grasp.Reach", "first tick, then on each change"),
    ChannelSpec("/tf", "foxglove.FrameTransforms", "every tick while the arm has a pose"),
    ChannelSpec("/scene", "foxglove.SceneUpdate", "at the start, then every 2 s"),
    ChannelSpec("/input", "grasp.Input", "each operator message except heartbeats"),
    ChannelSpec("/lease", "grasp.Lease", "each control-lease change"),
    ChannelSpec("/settings", "grasp.Settings", "at the start, then on each change"),
    ChannelSpec("/study", "grasp.StudyEvent", "each study-session event"),
    ChannelSpec("/recording", "grasp.RecordingStatus", "every second"),
)


# --------------------------------------------------------------------------- builders


def finite(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def estimate_message(snap: Snapshot) -> dict[str, Any] | None:
    tick = snap.tick
    est = tick.estimate
    if est is None:
        return None
    return {
        "tick": int(tick.index),
        "frame_id": None if tick.frame is None else int(tick.frame.index),
        "trial": int(getattr(est, "trial", 0)),
        "trial_step": int(getattr(est, "trial_step", 0)),
        "model": est.model,
        "probs": [float(p) for p in est.probs],
        "target": int(est.target),
        "target_name": est.target_name,
        "entropy": finite(est.entropy),
        "mutual_info": finite(est.mutual_info),
        "data_uncertainty": finite(est.data_uncertainty),
        "p_calibrated": finite(est.p_calibrated),
        "feature_distance": finite(getattr(est, "feature_distance", float("nan"))),
        "in_distribution": bool(getattr(est, "in_distribution", True)),
        "latency_ms": {k: float(v) for k, v in est.latency_ms.items()},
    }


def estimate_from_message(d: dict[str, Any]) -> Estimate:
    """The ``Estimate`` an ``/estimate`` message records (the inverse of
    :func:`estimate_message`; missing uncertainties are NaN)."""

    def f(x: Any) -> float:
        return float("nan") if x is None else float(x)

    return Estimate(
        probs=tuple(float(p) for p in d["probs"]),
        target=int(d["target"]),
        target_name=str(d["target_name"]),
        entropy=f(d["entropy"]),
        mutual_info=f(d["mutual_info"]),
        data_uncertainty=f(d["data_uncertainty"]),
        p_calibrated=f(d["p_calibrated"]),
        model=str(d["model"]),
        frame_index=int(d.get("frame_id") or 0),
        latency_ms=dict(d.get("latency_ms") or {}),
        trial=int(d.get("trial", 0)),
        trial_step=int(d.get("trial_step", 0)),
        feature_distance=f(d.get("feature_distance")),
        in_distribution=bool(d.get("in_distribution", True)),
    )


def arm_message(snap: Snapshot) -> dict[str, Any]:
    tick = snap.tick
    arm = tick.arm
    return {
        "tick": int(tick.index),
        "wrist_commanded_deg": float(tick.command.wrist_deg),
        "wrist_sent_deg": float(arm.wrist_cmd_deg),
        "wrist_actual_deg": float(arm.wrist_deg),
        "gripper_commanded_closed": bool(tick.command.gripper_closed),
        "gripper_actual_closed": bool(arm.gripper_closed),
        "healthy": bool(arm.healthy),
    }


def autonomy_message(snap: Snapshot) -> dict[str, Any]:
    a = snap.tick.autonomy
    return {
        "tick": int(snap.tick.index),
        "state": str(getattr(a.state, "value", a.state)),
        "reason": a.reason or None,
        "suspended_until": finite(a.suspended_until),
        "estop": bool(getattr(a, "estop", False)),
        "threshold": float(snap.threshold),
        "mode": str(snap.mode),
    }


def loop_message(snap: Snapshot) -> dict[str, Any]:
    tick = snap.tick
    return {
        "tick": int(tick.index),
        "timings_ms": {k: float(v) for k, v in tick.timings_ms.items()},
        "overruns": int(tick.overruns),
        "faults": [str(f) for f in tick.faults],
        "frame_age_s": finite(tick.frame_age_s),
    }


def quat_from_matrix(m: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (columns: the frame's axes in the parent)."""
    t = float(np.trace(m))
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)


def forearm_rotation(forward: Sequence[float], roll_deg: float) -> tuple[float, ...]:
    """Quaternion (x, y, z, w) of the forearm frame: x along ``forward`` (the camera's
    viewing direction), z up as far as the direction allows, rolled by ``roll_deg``."""
    f = np.asarray(forward, float)
    f = f / (np.linalg.norm(f) or 1.0)
    up = np.array([0.0, 0.0, 1.0])
    if abs(float(f @ up)) > 0.99:
        up = np.array([0.0, 1.0, 0.0])
    y = np.cross(up, f)
    y /= np.linalg.norm(y)
    z = np.cross(f, y)
    r = math.radians(roll_deg)
    y, z = math.cos(r) * y + math.sin(r) * z, -math.sin(r) * y + math.cos(r) * z
    return quat_from_matrix(np.stack([f, y, z], axis=1))


def wrist_rotation(wrist_deg: float) -> tuple[float, float, float, float]:
    """Quaternion of the wrist about the forearm's x axis."""
    h = math.radians(wrist_deg) / 2
    return math.sin(h), 0.0, 0.0, math.cos(h)
