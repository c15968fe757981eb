"""The corruption benchmark of our own task (``grasp robustness``; a unit of ``grasp
experiment``), in the spirit of ImageNet-C: the test frames of Clean and UfBg under every
camera corruption of :mod:`sim.corruptions` at each severity, through one or more
calibrated Bayesian recognizers.

Per model, test set, corruption and severity (severity 0: the frames as rendered), on all
frames and on the evident ones (the end-of-reach views of Table I):

* ``accuracy``; ``ece`` of p̂ (K = 10 bins, the paper's convention);
* ``auroc``: how well p̂ separates the errors (:func:`models.metrics.reliability.error_auroc`);
* ``confident_error@θ``: the share of frames wrong with p̂ ≥ θ (the wrist turns to the
  wrong grasp), for θ = 0.5 and 0.8; ``acting@θ``: the share right with p̂ ≥ θ;
* ``mean_p``: the mean p̂.

Frames: a deterministic sample of whole trials per set (``trials`` per set, the same
number per target, drawn with ``seed``), so the BGRU sees each reach as a sequence (a
smoke run may keep only each trial's last ``tail_frames``); every
frame of a chosen trial is corrupted with the seed ``(seed, crc32(split), frame)``, so a
frame gets the same corruption whatever else is sampled. The backbone features of a
condition are computed once and shared by every model on that backbone.

The result is ``robustness.json`` (:func:`run_benchmark`'s dict); :func:`summarize` reduces
it to the report's table (means over the sets and the severities).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from models.metrics.classification import DEFAULT_N_BINS, expected_calibration_error
from models.metrics.reliability import acting_rate, confident_error_rate, error_auroc

__all__ = [
    "FRAME_SUBSETS",
    "HARSH_SEVERITIES",
    "RESULT_FILE",
    "ROBUSTNESS_SETS",
    "RobustnessConfig",
    "condition_metrics",
    "run_benchmark",
    "select_trials",
    "summarize",
]

log = logging.getLogger(__name__)

RESULT_FILE = "robustness.json"
SCHEMA_VERSION = 1
#: Test sets of the benchmark and the dataset split each reads.
ROBUSTNESS_SETS: dict[str, str] = {"Clean": "clean", "UfBg": "ufbg"}
FRAME_SUBSETS = ("evident", "all")
#: The severities the issue's safety target is averaged over.
HARSH_SEVERITIES = (4, 5)
THETAS = (0.5, 0.8)
CLEAN = "none"  # the condition "as rendered", severity 0


def _corruption_names() -> tuple[str, ...]:
    from sim.corruptions import CORRUPTIONS

    return CORRUPTIONS


@dataclass(frozen=True)
class RobustnessConfig:
    """What the benchmark runs: corruptions × severities on ``trials`` trials per set."""

    corruptions: tuple[str, ...] = field(default_factory=_corruption_names)
    severities: tuple[int, ...] = (1, 2, 3, 4, 5)
    sets: tuple[str, ...] = tuple(ROBUSTNESS_SETS)
    trials: int | None = 16  # per set, the same number per target; None: every trial
    # Only the last N frames of each chosen trial (the end of the reach): a smoke run's
    # budget. None: whole trials (the BGRU sees each reach from its start).
    tail_frames: int | None = None
    seed: int = 0
    T: int = 100
    thetas: tuple[float, ...] = THETAS
    batch: int = 64

    def validate(self) -> None:
        from sim.corruptions import CORRUPTIONS, SEVERITIES

        bad = [c for c in self.corruptions if c not in CORRUPTIONS]
        if bad or not self.corruptions:
            raise UserError(
                f"unknown corruption(s) {', '.join(bad) or '(none given)'}; choose from "
                + ", ".join(CORRUPTIONS)
            )
        if not self.severities or any(s not in SEVERITIES for s in self.severities):
            raise UserError(
                f"severities must be among {', '.join(map(str, SEVERITIES))}; got "
                f"{list(self.severities)}"
            )
        unknown = [s for s in self.sets if s not in ROBUSTNESS_SETS]
        if unknown or not self.sets:
            raise UserError(
                f"test sets must be among {', '.join(ROBUSTNESS_SETS)}; got {list(self.sets)}"
            )
        if self.trials is not None and self.trials < 1:
            raise UserError(f"--trials must be at least 1; got {self.trials}")
        if self.tail_frames is not None and self.tail_frames < 1:
            raise UserError(f"tail_frames must be at least 1; got {self.tail_frames}")
        if self.T < 1:
            raise UserError(f"T must be at least 1; got {self.T}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "corruptions": list(self.corruptions),
            "severities": list(self.severities),
            "sets": list(self.sets),
            "trials": self.trials,
            "tail_frames": self.tail_frames,
            "seed": self.seed,
            "T": self.T,
            "thetas": list(self.thetas),
        }


# ------------------------------------------------------------------------ the metrics


def condition_metrics(
    correct: np.ndarray,
    p: np.ndarray,
    thetas: Sequence[float] = THETAS,
    passes: np.ndarray | None = None,
) -> dict[str, Any]:
    """The benchmark's numbers for one set of frames (``correct``: bool, ``p``: p̂;
    ``passes``: within the run's density gate, None: every frame). Autonomy acts on a
    frame when p̂ ≥ θ and the frame passes the gate; the confident-error and acting rates
    count those frames, ``acting_of_right@θ`` the share of the right frames that act, and
    ``gated`` the share the gate holds back."""
    ok = np.asarray(correct, dtype=bool)
    conf = np.asarray(p, dtype=np.float64)
    gate = np.ones(ok.shape, dtype=bool) if passes is None else np.asarray(passes, dtype=bool)
    out: dict[str, Any] = {"n": int(ok.size)}
    if ok.size == 0:
        return out
    out["accuracy"] = float(ok.mean())
    out["ece"] = float(expected_calibration_error(conf, ok, DEFAULT_N_BINS))
    out["auroc"] = error_auroc(ok, conf)
    acts_p = np.where(gate, conf, -1.0)  # a gated frame never reaches θ
    for th in thetas:
        out[f"confident_error@{th:g}"] = confident_error_rate(ok, acts_p, th)
        out[f"acting@{th:g}"] = acting_rate(ok, acts_p, th)
        out[f"acting_of_right@{th:g}"] = float(np.mean(acts_p[ok] >= th)) if ok.any() else math.nan
    out["gated"] = float(np.mean(~gate))
    out["mean_p"] = float(conf.mean())
    return out


# ------------------------------------------------------------------------ the frames


def select_trials(
    trial: np.ndarray, target: np.ndarray, n: int | None, *, seed: int, split: str
) -> list[np.ndarray]:
    """Row indices of ``n`` whole trials (each in time order), the same number per target
    as far as the set allows, drawn with ``(seed, crc32(split))``; every trial for None."""
    trial = np.asarray(trial)
    target = np.asarray(target)
    ids, first = np.unique(trial, return_index=True)
    if n is not None and n < len(ids):
        rng = np.random.default_rng([int(seed), zlib.crc32(split.encode())])
        by_target: dict[int, list[Any]] = {}
        for tid, row in zip(ids.tolist(), first.tolist(), strict=True):
            by_target.setdefault(int(target[row]), []).append(tid)
        pools = [list(rng.permutation(np.asarray(v))) for _, v in sorted(by_target.items())]
        chosen: list[Any] = []
        while len(chosen) < n:  # round robin over the targets
            for pool in pools:
                if pool and len(chosen) < n:
                    chosen.append(pool.pop(0))
        ids = np.sort(np.asarray(chosen))
    rows = [np.flatnonzero(trial == t) for t in ids]
    return [r for r in rows if r.size]


@dataclass
class _Set:
    name: str
    split: str
    frames: np.ndarray  # (N, H, W, 3) uint8, the chosen trials' frames in order
    frame_ids: np.ndarray  # the split's frame numbers (the corruption seeds)
    targets: np.ndarray
    evident: np.ndarray
    trials: list[np.ndarray]  # positions in ``frames``
    of_trials: int
    of_frames: int


def _load_set(data_root: Path, name: str, cfg: RobustnessConfig) -> _Set:
    from sim.dataset import load_split

    split_name = ROBUSTNESS_SETS[name]
    try:
        split = load_split(data_root, split_name)
    except (UserError, FileNotFoundError, OSError) as e:
        raise UserError(
            f"{data_root} has no complete {split_name!r} split ({e}); render it with "
            f"`grasp sim dataset --preset paper --seed 0 --splits clean,ufbg --out {data_root}`"
        ) from e
    lab = split.labels
    trials = select_trials(lab["trial"], lab["target"], cfg.trials, seed=cfg.seed, split=split_name)
    if cfg.tail_frames is not None:
        trials = [r[-cfg.tail_frames :] for r in trials]
    rows = np.concatenate(trials)
    pos, start = [], 0
    for r in trials:
        pos.append(np.arange(start, start + r.size))
        start += r.size
    frames = np.concatenate(list(split.frames.iter_batches(256, rows)), axis=0)
    return _Set(
        name=name,
        split=split_name,
        frames=frames,
        frame_ids=np.asarray(lab["frame"])[rows].astype(np.int64),
        targets=np.asarray(lab["target"])[rows].astype(np.int64),
        evident=np.asarray(lab["evident"])[rows].astype(bool),
        trials=pos,
        of_trials=len(np.unique(lab["trial"])),
        of_frames=len(lab["trial"]),
    )


# --------------------------------------------------------------------- the benchmark


@dataclass
class BenchmarkModel:
    """One recognizer of the benchmark: its run folder and its name in the tables (None:
    the head kind, ``BMLP``; the folder's name is added when two runs share a kind)."""

    run_dir: Path
    name: str | None = None


def _recognizers(
    models: Sequence[BenchmarkModel], T: int, seed: int
) -> tuple[list[str], list[Any], Any]:
    from models.catalog import display_name
    from models.inference.checkpoint import CheckpointError, load_run
    from models.inference.recognizer import BayesianRecognizer

    out = []
    names: list[str] = []
    backbone_ids = set()
    for m in models:
        if not Path(m.run_dir).is_dir():
            raise UserError(f"no trained model in {m.run_dir}; pass a run folder of grasp train")
        try:
            run = load_run(Path(m.run_dir), require_calibrator=True)
        except CheckpointError as e:
            raise UserError(f"{m.run_dir}: {e}") from e
        if not run.config.head.bayesian:
            raise UserError(
                f"{m.run_dir} is a {run.config.kind} run: the benchmark needs a Bayesian head "
                "(bmlp or bgru) with its calibration network"
            )
        if run.config.extra:
            raise UserError(
                f"{m.run_dir} takes extra inputs {list(run.config.extra)}; the benchmark "
                "feeds image features only"
            )
        backbone_ids.add((run.config.backbone_id, run.config.input_size))
        out.append(BayesianRecognizer(run, T=T, seed=seed))
        names.append(m.name or display_name(run.config.kind))
    if len(backbone_ids) > 1:
        raise UserError(
            "the runs were trained on different backbones "
            f"({', '.join(str(b) for b, _ in sorted(backbone_ids, key=str))}); benchmark "
            "them one at a time"
        )
    if len(set(names)) != len(names):
        names = [
            n if m.name or names.count(n) == 1 else f"{n} ({Path(m.run_dir).name})"
            for n, m in zip(names, models, strict=True)
        ]
    if len(set(names)) != len(names):
        raise UserError(f"two runs have the same name: {names}; pass each run once")
    return names, out, next(iter(backbone_ids))


def _check_backbone(backbone: Any, backbone_id: str | None) -> None:
    got = getattr(backbone, "id", None)
    if backbone_id is not None and got is not None and got != backbone_id:
        raise UserError(
            f"the runs were trained on features of backbone {backbone_id}, the backbone "
            f"given is {got}"
        )


def run_benchmark(
    models: Sequence[BenchmarkModel],
    data_root: Path,
    cfg: RobustnessConfig,
    *,
    backbone: Any = None,
    progress: bool = True,
    command: str = "",
    features_cache: Path | None = None,
) -> dict[str, Any]:
    """Every condition of ``cfg`` through every model; the ``robustness.json`` dict.

    ``backbone`` (anything with ``features(rgb_batch)``, e.g. the experiment's) defaults
    to the shipped backbone at the runs' input size. ``features_cache``: a folder that
    keeps each condition's backbone features (:class:`ConditionFeatures`), so a later
    run on the same sample (other heads, calibrators or gates) skips the backbone."""
    from tqdm import tqdm

    from sim.corruptions import PARAMETERS, corrupt

    cfg.validate()
    if not models:
        raise UserError("the benchmark needs at least one run (--run RUN)")
    data_root = Path(data_root)
    if not data_root.is_dir():
        raise UserError(
            f"no dataset in {data_root}; render the test sets with `grasp sim dataset "
            f"--preset paper --seed 0 --splits clean,ufbg --out {data_root}`"
        )
    t0 = time.perf_counter()
    names, recs, (backbone_id, input_size) = _recognizers(models, cfg.T, cfg.seed)
    sets = [_load_set(data_root, s, cfg) for s in cfg.sets]
    if backbone is None:
        from models.backbone.extractor import Backbone

        backbone = Backbone.load(input_size=input_size)
    _check_backbone(backbone, backbone_id)
    cache = (
        ConditionFeatures(Path(features_cache), backbone_id, input_size, cfg)
        if features_cache is not None
        else None
    )
    conditions = [(CLEAN, 0)] + [(c, s) for c in cfg.corruptions for s in cfg.severities]
    results: dict[str, dict[str, dict[str, dict[str, Any]]]] = {n: {} for n in names}
    total = sum(len(s.frames) for s in sets) * len(conditions)
    bar = tqdm(total=total, desc="robustness", unit="frame", disable=not progress)
    try:
        for st in sets:
            split_key = zlib.crc32(st.split.encode())
            for name, severity in conditions:
                hit = None if cache is None else cache.load(st, name, severity)
                if hit is not None:
                    bar.update(len(st.frames))
                    _score(results, names, recs, st, name, severity, hit, cfg)
                    continue
                feats = []
                for a in range(0, len(st.frames), cfg.batch):
                    batch = st.frames[a : a + cfg.batch]
                    if severity:
                        ids = st.frame_ids[a : a + cfg.batch]
                        batch = np.stack(
                            [
                                corrupt(f, name, severity, seed=(cfg.seed, split_key, int(i)))
                                for f, i in zip(batch, ids, strict=True)
                            ]
                        )
                    feats.append(np.asarray(backbone.features(batch), dtype=np.float32))
                    bar.update(len(batch))
                x = np.concatenate(feats, axis=0)
                if cache is not None:
                    cache.save(st, name, severity, x)
                _score(results, names, recs, st, name, severity, x, cfg)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    return {
        "schema_version": SCHEMA_VERSION,
        "command": command,
        "config": cfg.to_dict(),
        "parameters": {c: list(PARAMETERS[c]) for c in cfg.corruptions},
        "backbone_id": backbone_id,
        "input_size": input_size,
        "models": {n: {"run": str(m.run_dir)} for n, m in zip(names, models, strict=True)},
        "sample": {
            st.name: {
                "split": st.split,
                "trials": len(st.trials),
                "frames": len(st.frames),
                "evident_frames": int(st.evident.sum()),
                "of_trials": st.of_trials,
                "of_frames": st.of_frames,
            }
            for st in sets
        },
        "results": results,
        "summary": summarize_results(results, cfg.severities, corruptions=cfg.corruptions),
        "seconds": round(seconds, 1),
    }


def _score(
    results: dict[str, Any],
    names: Sequence[str],
    recs: Sequence[Any],
    st: _Set,
    name: str,
    severity: int,
    x: np.ndarray,
    cfg: RobustnessConfig,
) -> None:
    for model, rec in zip(names, recs, strict=True):
        ev = rec.evaluate_trials(x, st.trials)
        ok = ev.target == st.targets
        p = np.asarray(ev.p_calibrated, dtype=np.float64)
        g = ev.in_distribution if ev.in_distribution is not None else np.ones(ok.shape, bool)
        ev_ = st.evident
        results[model].setdefault(st.name, {}).setdefault(name, {})[str(severity)] = {
            "all": condition_metrics(ok, p, cfg.thetas, g),
            "evident": condition_metrics(ok[ev_], p[ev_], cfg.thetas, g[ev_]),
        }


class ConditionFeatures:
    """Backbone features of the benchmark's conditions on disk, one ``.npy`` per test
    set, corruption and severity, in a folder named for what decides them: the backbone
    and its input size, the benchmark seed and the frame sample. A file is used only
    when its sidecar names the same split frames (their numbers), else recomputed."""

    def __init__(
        self, root: Path, backbone_id: str | None, input_size: int, cfg: RobustnessConfig
    ) -> None:
        tail = "all" if cfg.tail_frames is None else f"tail{cfg.tail_frames}"
        trials = "every" if cfg.trials is None else str(cfg.trials)
        self.dir = (
            Path(root) / f"{backbone_id}-{input_size}" / f"seed{cfg.seed}-trials{trials}-{tail}"
        )

    def _paths(self, st: _Set, name: str, severity: int) -> tuple[Path, Path]:
        stem = f"{st.split}-{name}-{severity}"
        return self.dir / f"{stem}.npy", self.dir / f"{stem}.json"

    @staticmethod
    def _key(st: _Set) -> str:
        return hashlib.sha256(np.ascontiguousarray(st.frame_ids).tobytes()).hexdigest()

    def load(self, st: _Set, name: str, severity: int) -> np.ndarray | None:
        npy, meta = self._paths(st, name, severity)
        if not (npy.is_file() and meta.is_file()):
            return None
        try:
            info = json.loads(meta.read_text())
            x = np.load(npy)
        except (OSError, ValueError) as e:
            log.warning("ignoring unreadable condition features %s (%s)", npy, e)
            return None
        if info.get("frames") != self._key(st) or x.shape[0] != len(st.frames):
            log.info("condition features %s are for other frames; recomputing", npy)
            return None
        return np.asarray(x, dtype=np.float32)

    def save(self, st: _Set, name: str, severity: int, x: np.ndarray) -> None:
        from core.atomic import write_json_atomic

        npy, meta = self._paths(st, name, severity)
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = npy.with_name(npy.name + ".partial.npy")
        np.save(tmp, np.asarray(x, dtype=np.float32))
        os.replace(tmp, npy)
        write_json_atomic(meta, {"frames": self._key(st), "n": len(st.frames)})


# ------------------------------------------------------------------------ the summary


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def summarize_results(
    results: Mapping[str, Mapping[str, Mapping[str, Mapping[str, Any]]]],
    severities: Sequence[int],
    frames: str = "evident",
    corruptions: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Per model and corruption, each metric averaged over the test sets and the
    severities (``none``: the clean frames); ``harsh`` the same over severities 4–5 where
    they were run; ``by_severity`` per corruption and severity (mean over the sets)."""
    out: dict[str, Any] = {"frames": frames, "severities": list(severities)}
    from models.catalog import HEAD_KINDS, display_name

    known = [display_name(k) for k in HEAD_KINDS]  # BMLP before BGRU, whatever the file says
    models: dict[str, Any] = {}
    for model in sorted(results, key=lambda m: (known.index(m) if m in known else len(known), m)):
        per_set = results[model]
        rows: dict[str, Any] = {}
        found = {c for s in per_set.values() for c in s}
        order = [CLEAN, *(corruptions or ()), *sorted(found)]
        corruptions_here = [c for c in dict.fromkeys(order) if c in found]
        for c in corruptions_here:
            cells = [
                per_set[s][c][sev][frames] for s in per_set for sev in (per_set[s].get(c) or {})
            ]
            keys = [k for k in (cells[0] if cells else {}) if k != "n"]
            row: dict[str, Any] = {
                k: _mean([cell.get(k, math.nan) for cell in cells]) for k in keys
            }
            row["n"] = int(sum(cell.get("n", 0) for cell in cells))
            harsh = [
                per_set[s][c][str(sev)][frames]
                for s in per_set
                for sev in HARSH_SEVERITIES
                if str(sev) in (per_set[s].get(c) or {})
            ]
            if harsh and c != CLEAN:
                row["harsh"] = {k: _mean([h.get(k, math.nan) for h in harsh]) for k in keys}
            by_sev: dict[str, Any] = {}
            for sev in sorted({sv for s in per_set for sv in (per_set[s].get(c) or {})}, key=int):
                got = [per_set[s][c][sev][frames] for s in per_set if sev in per_set[s].get(c, {})]
                by_sev[sev] = {k: _mean([g.get(k, math.nan) for g in got]) for k in keys}
            row["by_severity"] = by_sev
            rows[c] = row
        models[model] = rows
    out["models"] = models
    return out


def summarize(doc: Mapping[str, Any], frames: str = "evident") -> dict[str, Any]:
    """The summary of a ``robustness.json`` dict over ``frames`` (evident or all), with
    its sample."""
    if frames not in FRAME_SUBSETS:
        raise ValueError(f"frames must be one of {FRAME_SUBSETS}; got {frames!r}")
    cfg = doc.get("config") or {}
    out = summarize_results(
        doc.get("results") or {},
        cfg.get("severities") or [],
        frames,
        cfg.get("corruptions"),
    )
    out["sample"] = doc.get("sample") or {}
    out["thetas"] = cfg.get("thetas") or list(THETAS)
    return out


def format_table(summary: Mapping[str, Any]) -> str:
    """The summary as a plain-text table (the command's output)."""
    thetas = summary.get("thetas") or list(THETAS)
    cols = ["accuracy", "ece", "auroc"]
    cols += [f"confident_error@{t:g}" for t in thetas] + [f"acting@{t:g}" for t in thetas]
    cols += [f"acting_of_right@{thetas[0]:g}", "gated"]
    heads = ["acc", "ECE", "AUROC"] + [f"CE@{t:g}" for t in thetas] + [f"act@{t:g}" for t in thetas]
    heads += [f"actR@{thetas[0]:g}", "gated"]
    lines = []
    for model, rows in (summary.get("models") or {}).items():
        lines.append(
            f"{model} ({summary.get('frames')} frames; mean over sets and severities "
            f"{', '.join(map(str, summary.get('severities') or []))})"
        )
        lines.append(f"  {'corruption':16s}" + "".join(f"{h:>9s}" for h in heads))
        for c, row in rows.items():
            lines.append(f"  {c:16s}" + "".join(f"{_cell(row.get(k)):>9s}" for k in cols))
    return "\n".join(lines)


def _cell(x: Any) -> str:
    if not isinstance(x, int | float) or not math.isfinite(x):
        return "—"
    return f"{x:.3f}"
