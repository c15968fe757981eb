"""Where two runs of one experiment part: rendered frames, backbone features, or training.

Every ``metrics.json`` records, in ``run.digests``, the content hash of each dataset split
(the one the dataset manifest keeps) and a SHA-256 of each split's cached features. Two
runs of the same command on two machines can then be compared stage by stage
(``grasp compare A B``): the first stage whose digests differ is where the machines part,
and the numbers after it say how far the difference travelled. docs/evaluation.md
("Reproducibility") says what is exact on one machine and how far numbers move across CPUs.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

#: The stages of a run, in the order the data flows through them.
STAGES = ("frames", "features", "numbers")
#: metrics.json blocks that are not results (compared by the digests or not at all).
NOT_RESULTS = ("run", "figures", "notes", "claims", "schema_version")


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (first 16 hex digits)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def run_digests(data_root: Path, backbone_id: str) -> dict[str, dict[str, str]]:
    """``{"frames": {split: hash}, "features": {split: sha256}}`` of what a run read."""
    from models.backbone.features import cache_paths
    from sim.dataset import read_manifest

    splits = read_manifest(data_root).get("splits", {})
    frames = {name: str(s["hash"]) for name, s in sorted(splits.items()) if s.get("hash")}
    features = {}
    for name in frames:
        npy, _ = cache_paths(data_root, name, backbone_id)
        if npy.is_file():
            features[name] = file_digest(npy)
    return {"frames": frames, "features": features}


def _numbers(doc: Any, path: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(doc, bool):
        return
    if isinstance(doc, int | float):
        yield path, float(doc)
    elif isinstance(doc, Mapping):
        for k, v in doc.items():
            yield from _numbers(v, f"{path}.{k}" if path else str(k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _numbers(v, f"{path}[{i}]")


def _results(doc: Mapping[str, Any]) -> dict[str, float]:
    body = {k: v for k, v in doc.items() if k not in NOT_RESULTS}
    return dict(_numbers(body))


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def compare_runs(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Stage-by-stage comparison of two ``metrics.json`` documents.

    ``parted_at``: the first of :data:`STAGES` that differs (None: identical results);
    per stage the splits whose digests differ; the count of result numbers that differ,
    the largest accuracy gap (and where), and whether every claim got the same verdict.
    Runs written before digests were recorded compare on their numbers alone
    (``digests_known`` False).
    """
    da, db = a.get("run", {}).get("digests"), b.get("run", {}).get("digests")
    stages: dict[str, list[str]] = {}
    if da and db:
        for stage in ("frames", "features"):
            xa, xb = da.get(stage, {}), db.get(stage, {})
            stages[stage] = sorted(s for s in set(xa) | set(xb) if xa.get(s) != xb.get(s))
    na, nb = _results(a), _results(b)
    common = sorted(set(na) & set(nb))
    differ = [k for k in common if not _same(na[k], nb[k])]
    stages["numbers"] = differ
    gap, where = 0.0, None
    for k in differ:
        if k.startswith("accuracy.") and abs(na[k] - nb[k]) > gap:
            gap, where = abs(na[k] - nb[k]), k
    verdicts = [
        (ca.get("name"), ca.get("passed"), cb.get("passed"))
        for ca, cb in zip(a.get("claims", []), b.get("claims", []), strict=False)
    ]
    parted = next((s for s in STAGES if stages.get(s)), None)
    return {
        "digests_known": bool(da and db),
        "parted_at": parted,
        "differing_splits": {s: stages[s] for s in ("frames", "features") if s in stages},
        "numbers": len(common),
        "numbers_differing": len(differ),
        "only_in_one": len(set(na) ^ set(nb)),
        "max_accuracy_gap": gap,
        "max_accuracy_gap_at": where,
        "verdicts_equal": all(pa == pb for _, pa, pb in verdicts),
        "verdicts": [{"claim": n, "a": pa, "b": pb} for n, pa, pb in verdicts],
    }


def format_comparison(c: Mapping[str, Any]) -> str:
    lines = []
    if not c["digests_known"]:
        lines.append("digests: not recorded in both runs (older metrics.json); numbers only")
    for stage in ("frames", "features"):
        if stage in c["differing_splits"]:
            diff = c["differing_splits"][stage]
            lines.append(f"{stage}: " + (f"differ in {', '.join(diff)}" if diff else "identical"))
    lines.append(
        f"numbers: {c['numbers_differing']} of {c['numbers']} differ"
        + (
            f"; largest accuracy gap {100 * c['max_accuracy_gap']:.1f} points "
            f"({c['max_accuracy_gap_at']})"
            if c["max_accuracy_gap_at"]
            else ""
        )
    )
    same = "the same" if c["verdicts_equal"] else "NOT the same"
    lines.append(f"claims: {len(c['verdicts'])} verdicts, {same}")
    lines.append(f"parted at: {c['parted_at'] or 'nowhere (identical results)'}")
    return "\n".join(lines)
