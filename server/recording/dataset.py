"""``grasp dataset from-recordings``: labelled frames from console recordings.

A lab with its own forearm camera records reaches with the console; this module turns
those recordings into a dataset that ``grasp adapt`` (and ``grasp train``, ``grasp
evaluate``) read. Every camera frame gets its label from the recording itself, from the
first of these sources that applies to it:

``reach``
    the target of a scripted or demo reach: ``/reach`` says a reach is active and names
    its target.
``study``
    a study session's known target: between the session's ``start`` (which names its
    permutation) and its ``stop``, the object of the current action of the protocol
    (``server.study.protocol.session_actions``); each ``mark`` moves to the next action,
    an ``undo`` of a mark moves back.
``grasp``
    the grasp moment: the frames of the last ``window_s`` seconds before the gripper is
    commanded closed get the class whose grasp angle is nearest to the wrist's angle then.
    The label is refused (and the frames counted) when the wrist is more than
    ``max_offset_deg`` from every grasp angle, or when the second-nearest class's grasp
    angle is less than ``min_margin_deg`` further away than the nearest one (two classes'
    grasp angles too close to tell apart).

Frames without a trustworthy label are left out and counted by reason. Each recording
becomes one split (named after the file), so that adaptation can keep whole recordings
apart; the layout is the simulator's (``sim.dataset.format``): ``manifest.json``, and per
split ``split.json``, ``labels.npz`` and the frames as recorded (JPEG or PNG) in shards
that ``sim.dataset.FrameStore`` decodes. Every label row keeps its provenance: the file,
the channel, the log time and the label source. The backbone feature cache works on it as
on a rendered dataset.
"""

from __future__ import annotations

import bisect
import hashlib
import json
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from core.atomic import atomic_dir, prepare_output_dir, write_json_atomic
from core.errors import UserError
from server.recording.reader import messages, read_records
from server.recording.replay import grasp_angles_of

#: Written into ``manifest.json``; a reader checks ``source`` to tell it from a render.
FORMAT_VERSION = 1
SOURCE = "recordings"
CAMERA = "/camera"
SHARD_FRAMES = 512
#: Second half of a reach (progress ≥ this): the frames of the final approach, the
#: recordings' stand-in for the rendered data's evident segment.
EVIDENT_PROGRESS = 0.5

#: Label sources, in the order they are tried.
LABEL_SOURCES: tuple[str, ...] = ("reach", "study", "grasp")

#: Extra columns beside sim.dataset.format.LABEL_COLUMNS' frame/trial/step/time/target.
PROVENANCE_COLUMNS: dict[str, str] = {
    "recording": "the recording (file) the frame comes from",
    "channel": "the recording's channel of the frame",
    "log_time_ns": "the frame's log time in the recording (ns since the epoch)",
    "label_source": "where the label comes from: reach, study or grasp",
    "progress": "position of the frame in its reach, 0 (first) to 1 (last)",
}


@dataclass(frozen=True)
class GraspRule:
    """When the wrist angle at a grasp is trusted as the label of the frames before it."""

    window_s: float = 2.0
    max_offset_deg: float = 15.0
    min_margin_deg: float = 10.0

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise UserError(f"the grasp window must be positive seconds; got {self.window_s}")
        if not self.max_offset_deg > 0 or not self.min_margin_deg >= 0:
            raise UserError("the grasp angle tolerances must be positive")

    def label(self, wrist_deg: float, angles: dict[int, float]) -> tuple[int | None, str]:
        """The class of a grasp at ``wrist_deg`` and why (None and the reason when refused)."""
        if not angles:
            return None, "grasp refused: the recording names no grasp angles"
        ranked = sorted(angles.items(), key=lambda kv: (abs(kv[1] - wrist_deg), kv[0]))
        best, d1 = ranked[0][0], abs(ranked[0][1] - wrist_deg)
        if d1 > self.max_offset_deg:
            return None, "grasp refused: the wrist is far from every grasp angle"
        if len(ranked) > 1 and abs(ranked[1][1] - wrist_deg) - d1 < self.min_margin_deg:
            return None, "grasp refused: two classes' grasp angles are too close"
        return best, "grasp"


@dataclass
class _Label:
    target: int
    source: str
    trial_key: tuple[Any, ...]


@dataclass
class RecordingFrames:
    """The labelled frames of one recording, and the count of those left out."""

    file: Path
    split: str
    images: list[bytes] = field(default_factory=list)
    formats: list[str] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)
    target: list[int] = field(default_factory=list)
    source: list[str] = field(default_factory=list)
    trial_key: list[tuple[Any, ...]] = field(default_factory=list)
    left_out: Counter[str] = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.images)


def _timeline(changes: list[tuple[int, Any]]) -> tuple[list[int], list[Any]]:
    changes.sort(key=lambda c: c[0])
    return [c[0] for c in changes], [c[1] for c in changes]


def _at(times: list[int], values: list[Any], ns: int) -> Any:
    """The value in force at ``ns`` (the latest change logged at or before it)."""
    i = bisect.bisect_right(times, ns) - 1
    return values[i] if i >= 0 else None


def _study_states(
    events: list[tuple[int, dict[str, Any]]], class_of: dict[str, int]
) -> list[tuple[int, Any]]:
    """(log time, (session, event number, class) or a reason string or None) at each
    study event; each event that changes the action starts a new trial."""
    from server.study.protocol import ACTIONS_PER_SESSION, session_actions

    out: list[tuple[int, Any]] = []
    actions: list[Any] | None = None
    step = 0
    session: Any = None
    for ns, ev in events:
        kind = ev.get("kind")
        data = ev.get("data") or {}
        if kind == "start":
            try:
                actions = session_actions(list(data["permutation"]))
            except (KeyError, TypeError, ValueError):
                actions = None
            session, step = ev.get("session_id"), 0
        elif kind == "resume":
            # A resumed session's file does not say where its objects stand.
            actions, session = None, ev.get("session_id")
            out.append((ns, "study: a resumed session's file does not name its permutation"))
            continue
        elif kind == "mark":
            step += 1
        elif kind == "undo" and data.get("kind") == "mark":
            step = max(0, step - 1)
        elif kind in ("stop", "interrupted"):
            actions = None
            out.append((ns, None))
            continue
        else:
            continue
        if actions is None:
            out.append((ns, "study: the session's start names no permutation"))
        elif step >= ACTIONS_PER_SESSION:
            out.append((ns, None))  # every action marked: nothing is being grasped
        else:
            name = actions[step].object.name
            k = class_of.get(name)
            out.append(
                (ns, (session, len(out), k) if k is not None else f"study: {name} is no class")
            )
    return out


def _grasps(
    arm: list[tuple[int, dict[str, Any]]], angles: dict[int, float], rule: GraspRule
) -> list[tuple[int, int, int | None, str]]:
    """(window start ns, close ns, class or None, source or reason) per gripper close."""
    out = []
    prev_closed = False
    last_open_ns: int | None = None
    for ns, a in arm:
        closed = bool(a.get("gripper_commanded_closed"))
        if closed and not prev_closed:
            start = ns - int(rule.window_s * 1e9)
            if last_open_ns is not None:
                start = max(start, last_open_ns)
            k, why = rule.label(float(a.get("wrist_actual_deg", float("nan"))), angles)
            out.append((start, ns, k, why))
        if not closed and prev_closed:
            last_open_ns = ns
        prev_closed = closed
    return out


def split_name(path: Path, taken: set[str]) -> str:
    """A split name for a recording: its file stem, letters/digits/-/_ only, unique."""
    base = re.sub(r"[^A-Za-z0-9_-]+", "-", Path(path).stem).strip("-") or "recording"
    name, n = base, 1
    while name in taken or name == "features":
        n += 1
        name = f"{base}-{n}"
    taken.add(name)
    return name


def label_recording(
    path: Path,
    split: str,
    *,
    class_names: Sequence[str],
    rule: GraspRule,
    sources: Sequence[str] = LABEL_SOURCES,
) -> RecordingFrames:
    """The frames of ``path`` with their labels (see the module docstring)."""
    path = Path(path)
    out = RecordingFrames(file=path, split=split)
    meta = read_records(path).metadata.get("grasp", {})
    class_of = {str(n): i for i, n in enumerate(class_names)}
    angles = grasp_angles_of(meta) if "grasp" in sources else {}
    reach: list[tuple[int, Any]] = []
    study: list[tuple[int, dict[str, Any]]] = []
    arm: list[tuple[int, dict[str, Any]]] = []
    cams: list[tuple[int, bytes, str]] = []
    for m in messages(path, topics={CAMERA, "/reach", "/study", "/arm"}):
        if m.topic == CAMERA:
            cams.append((m.log_time, bytes(m.decoded.data), str(m.decoded.format)))
        elif m.topic == "/reach":
            reach.append((m.log_time, m.decoded))
        elif m.topic == "/study":
            study.append((m.log_time, m.decoded))
        else:
            arm.append((m.log_time, m.decoded))
    # A reach is one trial from the tick it starts; a new target or run position starts
    # the next one.
    reach_n: list[tuple[int, Any]] = []
    count = 0
    prev: tuple[Any, ...] | None = None
    for ns, r in reach:
        key = (r.get("target"), r.get("run_position")) if r.get("active") else None
        if key is not None and key != prev:
            count += 1
        reach_n.append((ns, None if key is None else (count, r.get("target"))))
        prev = key
    rt, rv = _timeline(reach_n)
    st, sv = _timeline(_study_states(study, class_of))
    grasps = _grasps(arm, angles, rule) if "grasp" in sources else []
    g_starts = [g[0] for g in grasps]
    n_classes = len(class_names)
    for ns, data, fmt in cams:
        label: _Label | None = None
        why = "no reach, study action or grasp names a target"
        if "reach" in sources:
            r = _at(rt, rv, ns)
            if r is not None:
                k = r[1]
                if k is None or not 0 <= int(k) < n_classes:
                    why = "reach: the target is no defined class"
                else:
                    label = _Label(int(k), "reach", ("reach", r[0]))
        if label is None and "study" in sources:
            s = _at(st, sv, ns)
            if isinstance(s, tuple) and s[2] is not None:
                label = _Label(int(s[2]), "study", ("study", s[0], s[1]))
            elif isinstance(s, str):
                why = s
        if label is None and grasps:
            # the first grasp whose window holds the frame
            # windows end at their close and the next starts after the gripper opened
            # again: they are sorted and do not overlap
            i = bisect.bisect_right(g_starts, ns) - 1
            if i >= 0 and ns <= grasps[i][1]:
                g = grasps[i]
                if g[2] is None:
                    why = g[3]
                else:
                    label = _Label(int(g[2]), "grasp", ("grasp", g[1]))
        if label is None:
            out.left_out[why] += 1
            continue
        out.images.append(data)
        out.formats.append(fmt)
        out.log_ns.append(ns)
        out.target.append(label.target)
        out.source.append(label.source)
        out.trial_key.append(label.trial_key)
    return out


def _label_table(rf: RecordingFrames, class_names: Sequence[str]) -> dict[str, np.ndarray]:
    n = len(rf)
    trial = np.zeros(n, np.int64)
    step = np.zeros(n, np.int64)
    progress = np.zeros(n, np.float64)
    time_s = np.zeros(n, np.float64)
    keys: dict[tuple[Any, ...], int] = {}
    for i, key in enumerate(rf.trial_key):
        trial[i] = keys.setdefault(key, len(keys))
    ns = np.asarray(rf.log_ns, np.int64)
    for t in range(len(keys)):
        idx = np.flatnonzero(trial == t)
        step[idx] = np.arange(len(idx))
        progress[idx] = np.arange(len(idx)) / max(len(idx) - 1, 1)
        time_s[idx] = (ns[idx] - ns[idx[0]]) / 1e9
    target = np.asarray(rf.target, np.int64)
    return {
        "frame": np.arange(n, dtype=np.int64),
        "trial": trial,
        "step": step,
        "time": time_s,
        "target": target,
        "target_name": np.asarray([class_names[k] for k in target], dtype=str).reshape(n),
        "target_defined": np.ones(n, bool),
        "evident": progress >= EVIDENT_PROGRESS,
        "progress": progress,
        "recording": np.asarray([str(rf.file)] * n, dtype=str).reshape(n),
        "channel": np.asarray([CAMERA] * n, dtype=str).reshape(n),
        "log_time_ns": ns,
        "label_source": np.asarray(rf.source, dtype=str).reshape(n),
        "kind": np.asarray(["recording"] * n, dtype=str).reshape(n),
    }


def _check_trial_order(labels: dict[str, np.ndarray]) -> None:
    # sim.dataset.Split.trials() reads trials as runs of equal ids: frames of one trial
    # must be contiguous, which holds because a trial's frames are consecutive in time.
    trial = labels["trial"]
    if len(trial) and np.any(np.diff(trial) < 0):
        raise AssertionError("trials of a recording are not contiguous")


def _write_split(
    folder: Path, rf: RecordingFrames, labels: dict[str, np.ndarray]
) -> dict[str, Any]:
    folder.mkdir(parents=True)
    h = hashlib.sha256()
    shards: list[dict[str, Any]] = []
    for s in range(0, len(rf), SHARD_FRAMES):
        chunk = rf.images[s : s + SHARD_FRAMES]
        for b in chunk:
            h.update(b)
        sizes = np.array([len(b) for b in chunk], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        name = f"frames-{len(shards):05d}.npz"
        np.savez(folder / name, data=np.frombuffer(b"".join(chunk), np.uint8), offsets=offsets)
        shards.append({"file": name, "frames": len(chunk)})
    np.savez_compressed(folder / "labels.npz", **labels)  # type: ignore[arg-type]
    for key in sorted(labels):
        a = np.ascontiguousarray(labels[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    info = {
        "name": rf.split,
        "kind": "recording",
        "source": str(rf.file),
        "storage": "jpeg",  # encoded frames as recorded (JPEG or PNG), decoded by OpenCV
        "camera_formats": sorted(set(rf.formats)),
        "trials": int(labels["trial"].max()) + 1 if len(rf) else 0,
        "frames": len(rf),
        "shards": shards,
        "label_sources": dict(Counter(rf.source)),
        "left_out": dict(rf.left_out),
        "hash": h.hexdigest(),
    }
    write_json_atomic(folder / "split.json", info)
    return info


def _class_names_of(path: Path) -> tuple[str, ...]:
    meta = read_records(path).metadata.get("grasp", {})
    try:
        names = json.loads(meta.get("class_names") or "[]")
    except json.JSONDecodeError:
        names = []
    if not names:
        raise UserError(f"{path} names no classes (its grasp metadata has no class_names)")
    return tuple(str(n) for n in names)


def from_recordings(
    files: Sequence[Path],
    out: Path,
    *,
    rule: GraspRule | None = None,
    sources: Sequence[str] = LABEL_SOURCES,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Write the dataset of ``files`` into ``out``; returns its manifest."""
    if not files:
        raise UserError("give at least one recording (an .mcap file)")
    bad = [s for s in sources if s not in LABEL_SOURCES]
    if bad or not sources:
        raise UserError(
            f"unknown label source {', '.join(bad) or '(none)'}; choose from "
            f"{', '.join(LABEL_SOURCES)}"
        )
    rule = rule or GraspRule()
    out = prepare_output_dir(Path(out), overwrite=overwrite)
    paths = [Path(f) for f in files]
    for p in paths:
        if not p.is_file():
            raise UserError(f"no recording at {p}")
    if len({p.resolve() for p in paths}) != len(paths):
        raise UserError("a recording is given twice; each file may appear once")
    names = _class_names_of(paths[0])
    for p in paths[1:]:
        other = _class_names_of(p)
        if other != names:
            raise UserError(
                f"{p} was recorded with classes {list(other)}, {paths[0]} with {list(names)}; "
                "make one dataset per set of classes"
            )
    taken: set[str] = set()
    splits: dict[str, Any] = {}
    left_total: Counter[str] = Counter()
    with atomic_dir(out) as tmp:
        for p in tqdm(paths, desc="recordings", unit="file", disable=not progress):
            rf = label_recording(
                p, split_name(p, taken), class_names=names, rule=rule, sources=sources
            )
            labels = _label_table(rf, names)
            _check_trial_order(labels)
            info = _write_split(tmp / rf.split, rf, labels)
            left_total.update(rf.left_out)
            splits[rf.split] = {
                "file": str(p),
                "frames": info["frames"],
                "trials": info["trials"],
                "label_sources": info["label_sources"],
                "left_out": info["left_out"],
                "hash": info["hash"],
            }
        manifest = {
            "format": FORMAT_VERSION,
            "source": SOURCE,
            "class_names": list(names),
            "config": {
                "sources": list(sources),
                "grasp_window_s": rule.window_s,
                "grasp_max_offset_deg": rule.max_offset_deg,
                "grasp_min_margin_deg": rule.min_margin_deg,
                "evident_progress": EVIDENT_PROGRESS,
            },
            "columns": PROVENANCE_COLUMNS,
            "splits": splits,
            "left_out": dict(left_total),
        }
        write_json_atomic(tmp / "manifest.json", manifest)
    return manifest


def format_counts(manifest: dict[str, Any]) -> str:
    """One line per recording (frames kept by source, left out), then the totals."""
    lines = []
    kept: Counter[str] = Counter()
    for name, s in manifest["splits"].items():
        kept.update(s["label_sources"])
        by = ", ".join(f"{k} {v}" for k, v in sorted(s["label_sources"].items())) or "none"
        left = sum(s["left_out"].values())
        lines.append(
            f"{name}: {s['frames']} frames in {s['trials']} reaches ({by}); {left} left out"
        )
    lines.append(
        f"kept {sum(kept.values())} frames: "
        + (", ".join(f"{k} {v}" for k, v in sorted(kept.items())) or "none")
    )
    left_out = manifest["left_out"]
    lines.append(f"left out {sum(left_out.values())} frames without a trustworthy label:")
    for why, n in sorted(left_out.items(), key=lambda kv: -kv[1]):
        lines.append(f"  {n:7d}  {why}")
    return "\n".join(lines)
