"""What the dashboard shows of a recording: one time axis with the camera frames, p̂ and
the uncertainties, the wrist (commanded and actual), autonomy, key presses, the session's
marks and counting errors (after undo, as the session detail counts them); and the camera
frame nearest a time."""

from __future__ import annotations

import functools
import threading
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Schema

from core.errors import UserError
from server.recording.reader import is_complete, messages, protobuf_class

TIMELINE_TOPICS = {"/camera", "/estimate", "/arm", "/autonomy", "/input", "/study"}
_cache_lock = threading.Lock()
_cache: dict[tuple[str, int, int], dict[str, Any]] = {}


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else round(float(x), nd)


def timeline(path: Path) -> dict[str, Any]:
    """Series on seconds since the first message (cached per file version)."""
    st = Path(path).stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    with _cache_lock:
        got = _cache.get(key)
    if got is not None:
        return got
    t0: int | None = None
    frames: list[float] = []
    est: dict[str, list[Any]] = {
        k: [] for k in ("t", "p", "entropy", "mutual_info", "data_uncertainty", "target")
    }
    wrist: dict[str, list[Any]] = {"t": [], "commanded": [], "actual": []}
    autonomy: list[dict[str, Any]] = []
    keys: list[dict[str, Any]] = []
    study: list[dict[str, Any]] = []
    for m in messages(path, topics=TIMELINE_TOPICS):
        if t0 is None:
            t0 = m.log_time
        t = round((m.log_time - t0) / 1e9, 4)
        d = m.decoded
        if m.topic == "/camera":
            frames.append(t)
        elif m.topic == "/estimate":
            est["t"].append(t)
            est["p"].append(_r(d["p_calibrated"]))
            est["entropy"].append(_r(d["entropy"]))
            est["mutual_info"].append(_r(d["mutual_info"]))
            est["data_uncertainty"].append(_r(d["data_uncertainty"]))
            est["target"].append(d["target_name"])
        elif m.topic == "/arm":
            wrist["t"].append(t)
            wrist["commanded"].append(_r(d["wrist_commanded_deg"], 2))
            wrist["actual"].append(_r(d["wrist_actual_deg"], 2))
        elif m.topic == "/autonomy":
            autonomy.append({"t": t, "state": d["state"], "reason": d.get("reason")})
        elif m.topic == "/input":
            if d["type"] in ("keydown", "keyup", "release_all", "estop", "rearm"):
                keys.append(
                    {"t": t, "type": d["type"], "key": d.get("key"), "source": d.get("source")}
                )
        elif m.topic == "/study":
            study.append({"t": t, "kind": d["kind"], "session_t": d["t"], "data": d["data"]})
    if t0 is None:
        raise UserError(f"{path} holds no messages")
    marks, undone, errors = live_study_events(study)
    out = {
        "start_ns": t0,
        "duration_s": max([0.0, *frames, *wrist["t"], *est["t"]]),
        "complete": is_complete(path),
        "frames": frames,
        "estimate": est,
        "wrist": wrist,
        "autonomy": autonomy,
        "keys": keys,
        "marks": marks,
        "undone_marks": undone,
        "counting_errors": errors,
    }
    with _cache_lock:
        if len(_cache) > 8:
            _cache.clear()
        _cache[key] = out
    return out


def live_study_events(
    events: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    """(live marks, undone marks, live counting errors) of a file's ``/study`` events.

    An undo cancels the newest live mark or counting error of the session (the study
    service's rule; its ``data.kind`` names which), so replaying the file's events in
    order with a stack gives the marks the session detail counts. An undo whose target
    is in an earlier file of a resumed session finds nothing of this file to cancel.
    """
    stack: list[dict[str, Any]] = []
    undone: list[dict[str, Any]] = []
    for e in events:
        if e["kind"] in ("mark", "counting_error"):
            stack.append(e)
        elif e["kind"] == "undo" and stack:
            kind = e["data"].get("kind") if isinstance(e["data"], dict) else None
            if kind is None or stack[-1]["kind"] == kind:
                gone = stack.pop()
                if gone["kind"] == "mark":
                    undone.append({**gone, "undone_t": e["t"]})
    marks = [e for e in stack if e["kind"] == "mark"]
    errors = [e for e in stack if e["kind"] == "counting_error"]
    return marks, undone, errors


def frame_at(path: Path, t: float) -> tuple[bytes, str]:
    """(image bytes, "jpeg"|"png") of the last camera frame at or before ``t`` s after
    the first message (the first frame when ``t`` is before it)."""
    tl = timeline(path)
    target = tl["start_ns"] + int(max(0.0, t) * 1e9)
    if tl["complete"]:
        try:
            with open(path, "rb") as f:
                best = None
                for schema, _, msg in make_reader(f).iter_messages(
                    topics=["/camera"], starting_at=target - 2_000_000_000, ending_at=target
                ):
                    best = (schema, msg)
                if best is not None:
                    return _image(best[0], best[1].data)
        except (McapError, OSError, ValueError):
            pass  # fall back to reading it all
    best_img = None
    for m in messages(path, topics={"/camera"}):
        if best_img is None or m.log_time <= target:
            best_img = m.decoded
        if m.log_time > target:
            break
    if best_img is None:
        raise UserError(f"{path} has no camera frames")
    return bytes(best_img.data), str(best_img.format)


@functools.lru_cache(maxsize=8)
def _decoder(name: str, data: bytes) -> Any:
    return protobuf_class(Schema(id=0, name=name, encoding="protobuf", data=data))


def _image(schema: Any, data: bytes) -> tuple[bytes, str]:
    img = _decoder(schema.name, bytes(schema.data))()
    img.ParseFromString(data)
    return bytes(img.data), str(img.format)
