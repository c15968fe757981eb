"""Several seeds of one experiment: mean ± sd of every table number and of each claim.

``grasp experiment --seeds 0,1,2`` runs the pipeline once per seed (training and MC-mask
seed; the dataset is shared and rendered with the first seed) into ``OUT/seed-N`` and then
merges the per-seed ``metrics`` dicts here:

* :func:`mean_and_sd` averages every number of the table blocks (accuracy, calibration,
  post-hoc calibrators, decision, per-group confidences, per-artifact uncertainties,
  extra sensing, GrTj by progress and on all-motion frames, the corruption benchmark)
  over the seeds, keeping the tree's shape; the sample standard deviation (ddof = 1) goes
  into a tree of the same shape.
* :func:`seed_claims` checks each of the paper's findings on the seed-mean numbers (the
  criteria of :func:`models.experiment.report.check_claims`, unchanged), counts in how many seeds it
  held on its own, and gives the deciding margin (:func:`models.experiment.report.claim_margins`,
  positive when the finding holds) as mean ± sd.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_bytes_atomic, write_json_atomic
from core.errors import UserError
from models.experiment.report import (
    SCHEMA_VERSION,
    canonical_order,
    check_claims,
    claim_margins,
    jsonable,
    render_seed_summary,
)

log = logging.getLogger(__name__)

#: The metrics blocks averaged over seeds.
AVERAGED_BLOCKS = (
    "accuracy",
    "calibration",
    "posthoc",
    "decision",
    "confidence_by_group",
    "uncertainty_by_group",
    "uncertainty_by_artifact",
    "extra_sensing",
    "accuracy_by_progress",
    "grtj_gesture",
    "robustness",
)
#: What a block's table needs beside its numbers, kept from the seeds when they agree
#: (the severities and θs the corruption benchmark ran).
_DESCRIPTORS = {"robustness": ("frames", "severities", "thetas")}
# Per-bin reliability tables and the full threshold sweeps are per run; not averaged.
_SKIPPED_KEYS = frozenset({"reliability", "sweep", "binned", "curve", "bins"})


def _merge(values: Sequence[Any]) -> tuple[Any, Any] | None:
    first = values[0]
    if isinstance(first, Mapping):
        mean: dict[str, Any] = {}
        sd: dict[str, Any] = {}
        for key in first:
            if key in _SKIPPED_KEYS or not all(isinstance(v, Mapping) and key in v for v in values):
                continue
            got = _merge([v[key] for v in values])
            if got is not None:
                mean[key], sd[key] = got
        return mean, sd
    if not all(
        v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values
    ):
        return None
    if all(v is None for v in values):
        return None
    arr = np.asarray([math.nan if v is None else v for v in values], dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    if len(finite) == 0:
        return math.nan, math.nan
    m = float(finite.mean())
    s = float(finite.std(ddof=1)) if len(finite) > 1 else 0.0
    return m, s


def mean_and_sd(per_seed: Sequence[Mapping[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The seed-mean metrics and the matching tree of standard deviations."""
    if not per_seed:
        raise ValueError("no seeds to merge")
    mean: dict[str, Any] = {}
    sd: dict[str, Any] = {}
    for block in AVERAGED_BLOCKS:
        vals = [m.get(block) for m in per_seed]
        if all(isinstance(v, Mapping) for v in vals):
            got = _merge(vals)
            if got is not None:
                mean[block], sd[block] = got
                blocks: list[Mapping[str, Any]] = [v for v in vals if isinstance(v, Mapping)]
                for key in _DESCRIPTORS.get(block, ()):
                    first = blocks[0].get(key)
                    if first is not None and all(b.get(key) == first for b in blocks):
                        mean[block][key] = first
    return mean, sd


def seed_claims(per_seed: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Each finding: passed on the seed means, seeds it held in, margin mean ± sd."""
    mean, _ = mean_and_sd(per_seed)
    on_mean = check_claims(mean)
    held = [[c.passed for c in check_claims(m)] for m in per_seed]
    margins = [claim_margins(m) for m in per_seed]
    out = []
    for i, claim in enumerate(on_mean):
        vals = np.asarray([mg[i][1] for mg in margins], dtype=np.float64)
        out.append(
            {
                "name": claim.name,
                "passed": claim.passed,
                "seeds_held": int(sum(h[i] for h in held)),
                "seeds": len(per_seed),
                "margin_name": margins[0][i][0],
                "margin_mean": float(vals.mean()),
                "margin_sd": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0,
                "evidence": claim.evidence,
            }
        )
    return out


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` → ``[0, 1, 2]``; UserError for anything else (negative, repeated)."""
    try:
        seeds = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UserError(
            f"--seeds takes comma-separated whole numbers, e.g. 0,1,2; got {text!r}"
        ) from None
    if not seeds:
        raise UserError("--seeds needs at least one seed, e.g. 0,1,2")
    if any(s < 0 for s in seeds):
        raise UserError(f"--seeds must be non-negative; got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds lists a seed twice: {text!r}")
    return seeds


def summarize_seeds(out: Path, per_seed: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    """Write ``OUT/metrics.json`` and ``OUT/report.html`` for the per-seed metrics."""
    out = Path(out)
    seeds = sorted(per_seed)
    runs = [canonical_order(per_seed[s]) for s in seeds]
    mean, sd = mean_and_sd(runs)
    first_run = dict(runs[0].get("run") or {})
    run = {k: v for k, v in first_run.items() if k not in ("seed", "seconds", "command")}
    run["seeds"] = seeds
    run["seconds_per_seed"] = {str(s): (per_seed[s].get("run") or {}).get("seconds") for s in seeds}
    summary = {
        "schema_version": SCHEMA_VERSION,
        "kind": "seed-summary",
        "seeds": seeds,
        "run": run,
        "mean": mean,
        "sd": sd,
        "claims": seed_claims(runs),
        "reports": [f"seed-{s}/report.html" for s in seeds],
    }
    write_json_atomic(out / "metrics.json", jsonable(summary))
    write_bytes_atomic(out / "report.html", render_seed_summary(summary).encode("utf-8"))
    return summary


def load_seed_metrics(out: Path, seed: int) -> dict[str, Any] | None:
    path = Path(out) / f"seed-{seed}" / "metrics.json"
    if not path.is_file():
        return None
    try:
        loaded: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return loaded
