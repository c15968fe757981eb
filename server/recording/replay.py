"""``grasp replay``: run a recognizer over the frames of a recording and compare.

The recording holds every new camera frame (``/camera``) with the estimate the console's
recognizer made of it (``/estimate``, which names its trial: the reach whose dropout
masks made it). Replay decodes each frame, starts the same trial before the first frame
of each reach (``reset(trial=…)``), steps the recognizer and puts both estimates side by
side. Both estimate streams then drive a wrist control unit (θ, dwell, hysteresis as
recorded, or as given) so that the report says when autonomy acted, and would have.

With the same model and seed and a lossless recording (``--record-camera png``) the
replayed estimates equal the recorded ones exactly; JPEG frames are what the console
streams but not what its recognizer saw, so they agree closely, not exactly.

``--calibrator RUN`` replays only the calibration: each recorded estimate keeps its
prediction and its three uncertainties, and the calibration network of ``RUN`` (fitted
for the same head kind) gives it a new p̂. No frame is decoded and no network runs, so
it works on any recording (JPEG frames too) and takes a moment; the report then says
when autonomy would have acted with that calibrator.
"""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from core.errors import UserError
from core.frame import Frame
from models.inference.estimate import Estimate
from server.control.wrist import AutonomyState, WristConfig, WristControlUnit
from server.recording.channels import estimate_from_message
from server.recording.reader import messages, read_records

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordedFrame:
    log_ns: int
    image: bytes
    format: str
    frame_id: int | None
    estimate: dict[str, Any] | None


def decode_image(data: bytes) -> np.ndarray:
    """RGB uint8 of a stored JPEG or PNG."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError("a camera frame of the recording cannot be decoded")
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def recorded_frames(path: Path) -> list[RecordedFrame]:
    """Camera frames in order, each with the estimate recorded for it (if any). The
    estimate is written right after its frame with the same log time."""
    out: list[RecordedFrame] = []
    pending: dict[int, dict[str, Any]] = {}
    cams: list[tuple[int, bytes, str]] = []
    for m in messages(path, topics={"/camera", "/estimate"}):
        if m.topic == "/camera":
            cams.append((m.log_time, bytes(m.decoded.data), str(m.decoded.format)))
        else:
            pending[m.log_time] = m.decoded
    for ns, data, fmt in cams:
        est = pending.get(ns)
        out.append(RecordedFrame(ns, data, fmt, None if est is None else est.get("frame_id"), est))
    return out


def target_names_of(meta: dict[str, str]) -> dict[int, str]:
    """Class index → object name of the file's targets (empty for an older file), so
    replayed reasons name the object as the console's did."""
    return {int(t["index"]): str(t["name"]) for t in json.loads(meta.get("targets") or "[]")}


def reason_target(reason: str | None, names: dict[int, str]) -> int | None:
    """The class an autonomy reason acts for (``… for the mug`` or ``… for class 2``)."""
    if not reason:
        return None
    by_name = {f"for the {n}": k for k, n in names.items()}
    for phrase, k in by_name.items():
        if reason.endswith(phrase):
            return k
    head, _, tail = reason.rpartition("for class ")
    return int(tail) if head and tail.isdigit() else None


def grasp_angles_of(meta: dict[str, str]) -> dict[int, float]:
    """Class index → grasp angle of the targets the console had (the ``targets`` of the
    file's ``grasp`` metadata). A file without them (written before they were recorded)
    gets the simulated arm's defined targets, with a warning."""
    targets = json.loads(meta.get("targets") or "[]")
    if targets:
        return {int(t["index"]): float(t["grasp_angle_deg"]) for t in targets}
    from hardware.sim_arm import grasp_angles

    log.warning(
        "the recording names no targets; replay uses the simulated arm's grasp angles %s",
        grasp_angles(),
    )
    return grasp_angles()


def _settings(path: Path) -> dict[str, Any]:
    got: dict[str, Any] = {}
    for m in messages(path, topics={"/settings"}):
        if not got:
            got = dict(m.decoded)  # the settings in force when the recording started
    return got


@dataclass
class UnitTrace:
    """When a wrist control unit fed one estimate stream went ``active``."""

    acted: list[dict[str, Any]] = field(default_factory=list)


def autonomy_trace(
    estimates: Sequence[tuple[float, Estimate | None]], config: WristConfig
) -> UnitTrace:
    unit = WristControlUnit(config)
    out = UnitTrace()
    prev: tuple[AutonomyState, int | None] | None = None
    for t, est in estimates:
        unit.update(est, t)
        st = unit.status
        key = (st.state, st.target if st.state == AutonomyState.ACTIVE else None)
        if key != prev and st.state == AutonomyState.ACTIVE:
            out.acted.append({"t": t, "target": st.target, "p": st.p_calibrated})
        prev = key
    return out


class Recalibrator:
    """Recorded estimates with the p̂ of another calibration network (``--calibrator``)."""

    def __init__(self, run_dir: Path, recorded_model: str | None) -> None:
        from models.inference.calibration import FastCalibrator, cap_at_head
        from models.inference.checkpoint import CheckpointError, load_run

        try:
            run = load_run(Path(run_dir), require_calibrator=True)
        except CheckpointError as e:
            raise UserError(f"--calibrator {run_dir}: {e}") from e
        if run.calibrator is None:  # load_run requires it; keeps the type checker honest
            raise UserError(f"--calibrator {run_dir}: the run has no calibrator")
        kind = run.config.kind
        if recorded_model is not None and kind != recorded_model:
            raise UserError(
                f"the calibrator of {run_dir} was fitted on the uncertainties of a {kind} "
                f"head; this recording's estimates come from {recorded_model}"
            )
        self._cal = FastCalibrator(run.calibrator)
        self._cap = cap_at_head
        self.model_name = f"{kind}-calibrator"

    def __call__(self, old: Estimate) -> Estimate:
        u = np.array([old.entropy, old.mutual_info, old.data_uncertainty], dtype=np.float64)
        p = self._cap(self._cal(u), max(old.probs)) if old.probs else self._cal(u)
        return replace(old, p_calibrated=float(p))


def replay(
    path: Path,
    run_dir: Path | None,
    *,
    calibrator: Path | None = None,
    seed: int | None = None,
    threshold: float | None = None,
    dwell_frames: int | None = None,
    hysteresis: float | None = None,
    recognizer: Any = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Replay ``path`` through the recognizer of ``run_dir`` (or ``recognizer``), or only
    through the calibration network of ``calibrator``; the comparison as a dict (see
    :func:`format_report`), per-frame rows under ``rows``."""
    if (run_dir is None) == (calibrator is None) and recognizer is None:
        raise UserError(
            "replay needs a recognizer's run folder (--run RUN) or a calibrator's "
            "(--calibrator RUN), one of the two"
        )
    contents = read_records(path)
    meta = contents.metadata.get("grasp", {})
    frames = recorded_frames(path)
    if not frames:
        raise UserError(f"{path} has no camera frames to replay")
    if seed is None:
        seed = int(meta.get("seed", 0))
    recalibrate: Recalibrator | None = None
    if calibrator is not None:
        model = meta.get("model")
        recalibrate = Recalibrator(calibrator, None if model in (None, "None") else str(model))
        if not any(fr.estimate is not None for fr in frames):
            raise UserError(f"{path} holds no estimates to recalibrate")
    elif recognizer is None:
        assert run_dir is not None
        from models.inference.recognizer import load_recognizer

        if not Path(run_dir).is_dir():
            raise UserError(f"no trained model in {run_dir}; pass a run folder of grasp train")
        recognizer = load_recognizer(Path(run_dir), seed=seed)
    settings = _settings(path)
    # Without the grasp angles every decision is "no grasp angle for class k": the
    # report would say autonomy never acted.
    angles = grasp_angles_of(meta)
    names = target_names_of(meta)
    rec_cfg = WristConfig(
        threshold=float(settings.get("threshold", 0.5)),
        suspend_s=float(settings.get("suspend_s", 3.0)),
        mode="manual" if settings.get("mode") == "manual" else "shared",
        grasp_angles=angles,
        target_names=names,
        hysteresis=float(settings.get("hysteresis", 0.0)),
        dwell_frames=int(settings.get("dwell_frames", 1)),
    )
    new_cfg = WristConfig(
        threshold=rec_cfg.threshold if threshold is None else float(threshold),
        suspend_s=rec_cfg.suspend_s,
        mode=rec_cfg.mode,
        grasp_angles=angles,
        target_names=names,
        hysteresis=rec_cfg.hysteresis if hysteresis is None else float(hysteresis),
        dwell_frames=rec_cfg.dwell_frames if dwell_frames is None else int(dwell_frames),
    )
    new_cfg.validate()
    t0 = frames[0].log_ns
    rows: list[dict[str, Any]] = []
    recorded: list[tuple[float, Estimate | None]] = []
    replayed: list[tuple[float, Estimate | None]] = []
    trial: int | None = None
    from_start = False  # the current trial's first frame is in the recording
    for i, fr in enumerate(tqdm(frames, desc="replay", unit="frame", disable=not progress)):
        t = (fr.log_ns - t0) / 1e9
        rec_trial = int(fr.estimate.get("trial", 0)) if fr.estimate is not None else trial
        if rec_trial is not None and rec_trial != trial:
            if recognizer is not None:
                try:
                    recognizer.reset(trial=rec_trial)  # the recorded reach's masks
                except TypeError:  # a recognizer without numbered trials
                    recognizer.reset()
            trial = rec_trial
            from_start = fr.estimate is not None and int(fr.estimate.get("trial_step", 0)) == 0
        old = estimate_from_message(fr.estimate) if fr.estimate is not None else None
        if recalibrate is not None:
            if old is None:
                continue  # nothing recorded to give a new p̂
            est = recalibrate(old)
        else:
            rgb = decode_image(fr.image)
            est = recognizer.step(Frame(rgb=rgb, t=t, source="replay", index=fr.frame_id or i))
        recorded.append((t, old))
        replayed.append((t, est))
        rows.append(
            {
                "t": t,
                "frame_id": fr.frame_id,
                "trial": trial,
                "from_trial_start": from_start,
                "recorded_target": None if old is None else old.target,
                "recorded_p": None if old is None else old.p_calibrated,
                "replay_target": est.target,
                "replay_p": est.p_calibrated,
                "replay_entropy": est.entropy,
                "replay_mutual_info": est.mutual_info,
                "replay_data_uncertainty": est.data_uncertainty,
                "same": old is not None
                and old.probs == est.probs
                and old.p_calibrated == est.p_calibrated
                and old.target == est.target,
            }
        )
    both = [r for r in rows if r["recorded_target"] is not None]
    # A reach that began before the recording did cannot be reproduced: its recurrent
    # state and mask draws depend on frames the file does not hold.
    whole = [r for r in both if r["from_trial_start"]]
    agree = sum(r["recorded_target"] == r["replay_target"] for r in both)
    dp = [abs(r["recorded_p"] - r["replay_p"]) for r in both]
    rec_trace = autonomy_trace(recorded, rec_cfg)
    console_acted = [
        {
            "t": (m.log_time - t0) / 1e9,
            "reason": m.decoded.get("reason"),
            "target": reason_target(m.decoded.get("reason"), names),
        }
        for m in messages(path, topics={"/autonomy"})
        if m.decoded.get("state") == "active"
    ]
    new_trace = autonomy_trace(replayed, new_cfg)
    return {
        "file": str(path),
        "camera_format": frames[0].format,
        "recorded_model": meta.get("model"),
        "replay_model": (recalibrate or recognizer).model_name,
        "replay_run": str(calibrator if recalibrate is not None else run_dir),
        "seed": seed,
        "frames": len(rows),
        "compared": len(both),
        "agreement": agree / len(both) if both else None,
        "identical": sum(bool(r["same"]) for r in both),
        "reproducible": len(whole),
        "reproducible_identical": sum(bool(r["same"]) for r in whole),
        "max_abs_dp": max(dp) if dp else None,
        "mean_abs_dp": float(np.mean(dp)) if dp else None,
        "grasp_angles": {str(k): v for k, v in sorted(angles.items())},
        "recorded_settings": {
            "threshold": rec_cfg.threshold,
            "dwell_frames": rec_cfg.dwell_frames,
            "hysteresis": rec_cfg.hysteresis,
        },
        "replay_settings": {
            "threshold": new_cfg.threshold,
            "dwell_frames": new_cfg.dwell_frames,
            "hysteresis": new_cfg.hysteresis,
        },
        "console_acted": console_acted,
        "recorded_acted": rec_trace.acted,
        "replay_acted": new_trace.acted,
        "rows": rows,
    }


def format_report(r: dict[str, Any]) -> str:
    def acts(xs: list[dict[str, Any]]) -> str:
        if not xs:
            return "never"
        return ", ".join(f"{a['t']:.2f} s → class {a['target']} (p {a['p']:.2f})" for a in xs)

    agree = "n/a" if r["agreement"] is None else f"{r['agreement']:.1%}"
    dp = (
        "n/a" if r["max_abs_dp"] is None else f"{r['max_abs_dp']:.4f} (mean {r['mean_abs_dp']:.4f})"
    )
    rs, ns = r["recorded_settings"], r["replay_settings"]
    return "\n".join(
        [
            f"replay of {r['file']} ({r['frames']} {r['camera_format']} frames)",
            f"recorded model {r['recorded_model']}  →  replay {r['replay_model']} "
            f"({r['replay_run']}, seed {r['seed']})",
            f"target agreement {agree} of {r['compared']} frames; identical estimates "
            f"{r['identical']} ({r['reproducible_identical']} of the {r['reproducible']} frames "
            f"of reaches recorded from their start); max |Δp̂| {dp}",
            "console went active at: "
            + (", ".join(f"{a['t']:.2f} s" for a in r["console_acted"]) or "never"),
            f"recorded estimates (θ {rs['threshold']:g}, dwell {rs['dwell_frames']}, "
            f"h {rs['hysteresis']:g}): {acts(r['recorded_acted'])}",
            f"replayed estimates (θ {ns['threshold']:g}, dwell {ns['dwell_frames']}, "
            f"h {ns['hysteresis']:g}): {acts(r['replay_acted'])}",
        ]
    )


def write_report(r: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """``out``.json (the summary) and ``out``.csv (p̂ traces, one row per frame)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    js = out.with_suffix(".json")
    cs = out.with_suffix(".csv")
    js.write_text(json.dumps({k: v for k, v in r.items() if k != "rows"}, indent=2) + "\n")
    with open(cs, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(r["rows"][0]))
        w.writeheader()
        w.writerows(r["rows"])
    return js, cs
