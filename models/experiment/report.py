"""metrics.json, the paper's claims checked against it, and a self-contained report.html.

The experiment pipeline fills a plain ``metrics`` dict (schema in ``docs/evaluation.md``);
this module only reads it. :func:`check_claims` tests the paper's findings on those
numbers with fixed, documented criteria — it never adapts a criterion to the data — and
:func:`write_report` writes ``metrics.json`` and ``report.html`` (tables, claims and the
figures embedded as base64 PNG; no external CSS, JS, fonts or images).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_bytes_atomic, write_json_atomic
from models.catalog import BAYESIAN_KINDS, HEAD_KINDS, display_name
from models.metrics.decision import DecisionSweep, bin_by_npc

__all__ = [
    "BASELINE_MODELS",
    "BAYESIAN_MODELS",
    "HIGH_SR_FRACTION",
    "NPC_LIMIT",
    "ROBUSTNESS_HEADING",
    "SCHEMA_VERSION",
    "Claim",
    "check_claims",
    "claim_margins",
    "decision_summary",
    "group_summary",
    "jsonable",
    "render_html",
    "render_seed_summary",
    "write_report",
]

SCHEMA_VERSION = 1
BAYESIAN_MODELS = tuple(display_name(k) for k in BAYESIAN_KINDS)
BASELINE_MODELS = tuple(display_name(k) for k in HEAD_KINDS if k not in BAYESIAN_KINDS)
MODELS = (*BAYESIAN_MODELS, *BASELINE_MODELS)
#: Test sets in the paper's table order.
SET_ORDER = ("Clean", "Noisy", "UfBg", "UdTg", "GrTj", "InSf")
# Blocks keyed {SET: {MODEL: ...}} (posthoc one level deeper), re-keyed by canonical_order.
_SET_BLOCKS = ("accuracy", "calibration", "decision")


def ordered_block(block: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """``block[set][model]`` re-keyed in the canonical set and model order (others last)."""
    sets = [ds for ds in SET_ORDER if ds in block] + [ds for ds in block if ds not in SET_ORDER]
    out: dict[str, dict[str, Any]] = {}
    for ds in sets:
        per = block[ds]
        models = [m for m in MODELS if m in per] + [m for m in per if m not in MODELS]
        out[ds] = {m: per[m] for m in models}
    return out


def canonical_order(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A shallow copy of ``metrics`` whose per-set blocks are in table order.

    ``metrics.json`` is written with sorted keys, so metrics read back from a file list
    the sets alphabetically; the tables and the claims' evidence follow the paper's order
    whatever order the numbers come in.
    """
    out = dict(metrics)
    for key in _SET_BLOCKS:
        if isinstance(out.get(key), Mapping):
            out[key] = ordered_block(out[key])
    if isinstance(out.get("posthoc"), Mapping):
        out["posthoc"] = {k: ordered_block(v) for k, v in out["posthoc"].items()}
    return out


# "High SR" for the decision claim: at least this fraction of the best SR any model
# reaches on that test set at any threshold.
HIGH_SR_FRACTION = 0.9
# "Few prediction changes": mean NPC strictly below this.
NPC_LIMIT = 2.0
MIDDLE_GROUPS = ("Noisy", "UfBg", "UdTg")


@dataclass(frozen=True)
class Claim:
    """One of the paper's findings, checked on our numbers."""

    name: str
    passed: bool
    evidence: str


# --------------------------------------------------------------------------- helpers


def jsonable(obj: Any) -> Any:
    """Plain-JSON copy of ``obj``: numpy scalars/arrays to Python, NaN/inf to ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def decision_summary(sweep: DecisionSweep) -> dict[str, Any]:
    """What metrics.json keeps of a threshold sweep: the curve, its Fig. 8 binning and
    the points the decision claim reads (best SR overall and with NPC < NPC_LIMIT)."""
    best_sr, best_npc, best_theta = sweep.best_sr()
    low_sr, low_npc, low_theta = sweep.best_sr(npc_below=NPC_LIMIT)
    return {
        "sweep": sweep.to_dict(),
        "binned": bin_by_npc(sweep.npc, sweep.sr).to_dict(),
        "best_sr": best_sr,
        "best_sr_npc": best_npc,
        "best_sr_theta": best_theta,
        "best_sr_npc_lt2": low_sr,
        "best_sr_npc_lt2_npc": low_npc,
        "best_sr_npc_lt2_theta": low_theta,
        "min_npc_with_action": _min_npc_with_action(sweep),
    }


def _min_npc_with_action(sweep: DecisionSweep) -> float:
    """Smallest mean NPC over thresholds at which at least one trial acted."""
    acted = sweep.npc > 0
    return float(sweep.npc[acted].min()) if acted.any() else float("nan")


def group_summary(values: Iterable[float]) -> dict[str, Any]:
    """``n``, median and quartiles of a frame group's values (for Figs. 5–6 claims)."""
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "median": None, "q25": None, "q75": None}
    q25, med, q75 = np.quantile(v, [0.25, 0.5, 0.75])
    return {"n": int(v.size), "median": float(med), "q25": float(q25), "q75": float(q75)}


def _num(x: Any) -> float:
    """A metrics value as float; missing/None is NaN."""
    if x is None:
        return float("nan")
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _fmt(x: Any, digits: int = 4) -> str:
    v = _num(x)
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def _pct(x: Any) -> str:
    v = _num(x)
    return "—" if not math.isfinite(v) else f"{100 * v:.2f}"


# ---------------------------------------------------------------------------- claims


def _claim_ece(metrics: Mapping[str, Any]) -> Claim:
    name = "Calibrated Bayesian ECE is below both softmax baselines on every test set"
    cal = metrics.get("calibration") or {}
    if not cal:
        return Claim(name, False, "not checked: metrics have no 'calibration' block")
    parts: list[str] = []
    ok_all = True
    for ds, per_model in cal.items():
        ece = {m: _num((per_model.get(m) or {}).get("ece")) for m in MODELS}
        missing = [m for m, v in ece.items() if not math.isfinite(v)]
        if missing:
            ok_all = False
            parts.append(f"{ds}: missing ECE for {', '.join(missing)} ✗")
            continue
        bad = [
            f"{b} {ece[b]:.4f} ≥ {s} {ece[s]:.4f}"
            for b in BAYESIAN_MODELS
            for s in BASELINE_MODELS
            if not ece[b] < ece[s]
        ]
        values = ", ".join(f"{m} {ece[m]:.4f}" for m in MODELS)
        if bad:
            ok_all = False
            parts.append(f"{ds}: {values} ✗ ({'; '.join(bad)})")
        else:
            parts.append(f"{ds}: {values} ✓")
    return Claim(name, ok_all, "; ".join(parts))


def _claim_decision(metrics: Mapping[str, Any]) -> Claim:
    name = (
        f"Bayesian models reach a high SR (≥ {HIGH_SR_FRACTION:g} × the best SR on the set) "
        f"with mean NPC < {NPC_LIMIT:g}; the softmax baselines do not"
    )
    dec = metrics.get("decision") or {}
    if not dec:
        return Claim(name, False, "not checked: metrics have no 'decision' block")
    parts: list[str] = []
    ok_all = True
    for ds, per_model in dec.items():
        present = [m for m in MODELS if m in per_model]
        if set(present) != set(MODELS):
            ok_all = False
            parts.append(f"{ds}: missing {', '.join(sorted(set(MODELS) - set(present)))} ✗")
            continue
        best = max(_num(per_model[m].get("best_sr")) for m in MODELS)
        bar = HIGH_SR_FRACTION * best
        low = {m: _num(per_model[m].get("best_sr_npc_lt2")) for m in MODELS}
        reaches = {m: math.isfinite(low[m]) and low[m] >= bar for m in MODELS}
        ok = all(reaches[m] for m in BAYESIAN_MODELS) and not any(
            reaches[m] for m in BASELINE_MODELS
        )
        ok_all &= ok
        vals = ", ".join(f"{m} {_fmt(low[m], 3)}" for m in MODELS)
        parts.append(
            f"{ds}: bar {bar:.3f} (best SR {best:.3f}); best SR with NPC<{NPC_LIMIT:g}: {vals} "
            f"{'✓' if ok else '✗'}"
        )
    return Claim(name, ok_all, "; ".join(parts))


def _claim_confidence_order(metrics: Mapping[str, Any]) -> Claim:
    name = (
        "Median calibrated probability is highest on Evident, lowest on Ambiguous, "
        "with Noisy, UfBg and UdTg in between"
    )
    groups = metrics.get("confidence_by_group") or {}
    parts: list[str] = []
    ok_all = True
    for model in BAYESIAN_MODELS:
        g = groups.get(model)
        if not g:
            ok_all = False
            parts.append(f"{model}: no per-group confidences ✗")
            continue
        med = {
            k: _num((g.get(k) or {}).get("median"))
            for k in ("Evident", *MIDDLE_GROUPS, "Ambiguous")
        }
        missing = [k for k, v in med.items() if not math.isfinite(v)]
        if missing:
            ok_all = False
            parts.append(f"{model}: missing {', '.join(missing)} ✗")
            continue
        mids = [med[k] for k in MIDDLE_GROUPS]
        ok = med["Evident"] > max(mids) and min(mids) > med["Ambiguous"]
        ok_all &= ok
        vals = ", ".join(f"{k} {v:.3f}" for k, v in med.items())
        parts.append(f"{model}: {vals} {'✓' if ok else '✗'}")
    return Claim(name, ok_all, "; ".join(parts))


def _claim_bgru_noisy(metrics: Mapping[str, Any]) -> Claim:
    name = "BGRU is more accurate than BMLP on Noisy (evident frames)"
    acc = (metrics.get("accuracy") or {}).get("Noisy") or {}
    bgru, bmlp = _num(acc.get("BGRU")), _num(acc.get("BMLP"))
    if not (math.isfinite(bgru) and math.isfinite(bmlp)):
        return Claim(name, False, "not checked: Noisy accuracy of BGRU or BMLP missing")
    ok = bgru > bmlp
    return Claim(name, ok, f"BGRU {100 * bgru:.2f}% vs BMLP {100 * bmlp:.2f}% {'✓' if ok else '✗'}")


def check_claims(metrics: Mapping[str, Any]) -> list[Claim]:
    """The paper's four findings, each with an honest pass/fail and its numbers.

    Criteria (fixed, see docs/evaluation.md): ECE — each Bayesian model's calibrated ECE
    strictly below each softmax baseline's on every set in ``calibration``; decision —
    on every set in ``decision``, both Bayesian models reach SR ≥ HIGH_SR_FRACTION × the
    best SR of any model at any θ using thresholds with mean NPC < NPC_LIMIT, and neither
    baseline does; confidence order — by median, Evident > each of Noisy/UfBg/UdTg >
    Ambiguous, for both Bayesian models; BGRU vs BMLP — Noisy accuracy strictly higher.
    Missing numbers fail the claim with "not checked"/"missing" in the evidence.
    """
    return [
        _claim_ece(metrics),
        _claim_decision(metrics),
        _claim_confidence_order(metrics),
        _claim_bgru_noisy(metrics),
    ]


def _nan_to(x: float, fill: float) -> float:
    return x if math.isfinite(x) else fill


def claim_margins(metrics: Mapping[str, Any]) -> list[tuple[str, float]]:
    """The deciding number of each finding of :func:`check_claims` (same order): a signed
    margin, positive when the finding holds, so that seeds can be averaged.

    ECE — the smallest (baseline ECE − Bayesian ECE) over sets and pairs; decision — the
    smallest of (Bayesian SR with NPC<2 − bar) and (bar − baseline SR with NPC<2) over sets
    (no threshold with NPC < 2 counts as SR 0); confidence order — the smallest of
    (Evident − each middle group) and (each middle group − Ambiguous) over both Bayesian
    models (medians); BGRU vs BMLP — the Noisy accuracy difference.
    """
    nan = float("nan")
    ece_m = nan
    for per in (metrics.get("calibration") or {}).values():
        e = {m: _num((per.get(m) or {}).get("ece")) for m in MODELS}
        for b in BAYESIAN_MODELS:
            for s in BASELINE_MODELS:
                d = e[s] - e[b]
                ece_m = d if not math.isfinite(ece_m) else min(ece_m, d)
    dec_m = nan
    for per in (metrics.get("decision") or {}).values():
        if not all(m in per for m in MODELS):
            continue
        bar = HIGH_SR_FRACTION * max(_nan_to(_num(per[m].get("best_sr")), 0.0) for m in MODELS)
        for m in MODELS:
            low = _nan_to(_num(per[m].get("best_sr_npc_lt2")), 0.0)
            d = low - bar if m in BAYESIAN_MODELS else bar - low
            dec_m = d if not math.isfinite(dec_m) else min(dec_m, d)
    conf_m = nan
    groups = metrics.get("confidence_by_group") or {}
    for model in BAYESIAN_MODELS:
        g = groups.get(model) or {}
        med = {k: _num((g.get(k) or {}).get("median")) for k in ("Evident", *MIDDLE_GROUPS)}
        med["Ambiguous"] = _num((g.get("Ambiguous") or {}).get("median"))
        for k in MIDDLE_GROUPS:
            for d in (med["Evident"] - med[k], med[k] - med["Ambiguous"]):
                conf_m = d if not math.isfinite(conf_m) else min(conf_m, d)
    acc = (metrics.get("accuracy") or {}).get("Noisy") or {}
    return [
        ("min over sets of (baseline ECE − Bayesian ECE)", ece_m),
        ("min over sets of the SR margin to the bar (NPC < 2)", dec_m),
        ("min gap between neighbouring groups' median p̂", conf_m),
        ("BGRU − BMLP accuracy on Noisy", _num(acc.get("BGRU")) - _num(acc.get("BMLP"))),
    ]


# ------------------------------------------------------------------------------ HTML

_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.3em 0.7em; text-align: right; }
th { background: #f0f0f0; } td.label, th.label { text-align: left; }
td.best { background: #cfe2ff; font-weight: bold; } td.second { background: #d1f0d1; }
.pass { color: #176d17; font-weight: bold; } .fail { color: #b00020; font-weight: bold; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; } .note { font-size: 0.9em; color: #555; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; font-size: 0.85em; }
"""


def _rank_classes(values: Sequence[float], *, higher_is_better: bool) -> list[str]:
    """CSS class per value: 'best', 'second' or ''; NaNs are never ranked."""
    finite = sorted({v for v in values if math.isfinite(v)}, reverse=higher_is_better)
    out = []
    for v in values:
        if not math.isfinite(v) or not finite:
            out.append("")
        elif v == finite[0]:
            out.append("best")
        elif len(finite) > 1 and v == finite[1]:
            out.append("second")
        else:
            out.append("")
    return out


def _table(header: Sequence[str], rows: Sequence[tuple[str, Sequence[str], Sequence[str]]]) -> str:
    """``rows``: (label, cell texts, cell classes)."""
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = []
    for label, cells, classes in rows:
        tds = "".join(
            f'<td class="{cls}">{html.escape(c)}</td>' if cls else f"<td>{html.escape(c)}</td>"
            for c, cls in zip(cells, classes, strict=True)
        )
        body.append(f'<tr><td class="label">{html.escape(label)}</td>{tds}</tr>')
    return f"<table><tr>{h}</tr>{''.join(body)}</table>"


def _models_in(block: Mapping[str, Mapping[str, Any]]) -> list[str]:
    seen = {m for per in block.values() for m in per}
    return [m for m in MODELS if m in seen] + sorted(seen - set(MODELS))


def _pm(text: str, sd: Any, fmt: Any) -> str:
    """``text`` followed by `` ± sd`` when a standard deviation is known."""
    v = _num(sd)
    return f"{text} ± {fmt(v)}" if math.isfinite(v) and text != "—" else text


def _table_accuracy(metrics: Mapping[str, Any], sd: Mapping[str, Any] | None = None) -> str:
    acc: Mapping[str, Mapping[str, Any]] = metrics.get("accuracy") or {}
    if not acc:
        return '<p class="note">No accuracy results.</p>'
    acc_sd: Mapping[str, Mapping[str, Any]] = (sd or {}).get("accuracy") or {}
    # GrTj's frames from the trial's first frame on (the definition before t = 0 was the
    # recognised gesture), shown under GrTj
    all_motion = (metrics.get("grtj_gesture") or {}).get("accuracy_all_motion")
    if isinstance(all_motion, Mapping) and "GrTj" in acc:
        merged: dict[str, Mapping[str, Any]] = {}
        for ds, per in acc.items():
            merged[ds] = per
            if ds == "GrTj":
                merged[GRTJ_ALL_MOTION] = all_motion
        acc = merged
        sd_all = ((sd or {}).get("grtj_gesture") or {}).get("accuracy_all_motion") or {}
        acc_sd = {**acc_sd, GRTJ_ALL_MOTION: sd_all}
    models = _models_in(acc)
    rows = []
    for ds, per in acc.items():
        vals = [_num(per.get(m)) for m in models]
        cells = [
            _pm(_pct(v), (acc_sd.get(ds) or {}).get(m), _pct) if sd else _pct(v)
            for v, m in zip(vals, models, strict=True)
        ]
        rows.append((ds, cells, _rank_classes(vals, higher_is_better=True)))
    return _table(["Test set", *models], rows)


#: Table I's row of GrTj accuracy on every frame while the arm moves (no t = 0).
GRTJ_ALL_MOTION = "GrTj, all motion"


def _grtj_note(metrics: Mapping[str, Any]) -> str:
    """What Table I's GrTj row counts: from the recognised gesture when the metrics say so,
    else (metrics written before that) every frame while the arm moves."""
    block = metrics.get("grtj_gesture")
    if not isinstance(block, Mapping):
        return (
            "GrTj: frames while the arm moves toward the target, from the trial's first frame "
            "(metrics written before t = 0 was the recognised gesture)."
        )
    rule = block.get("rule") or {}
    return (
        "GrTj: frames from the moment the reach-to-grasp gesture is recognised (t = 0: "
        f"forearm speed ≥ {_fmt(rule.get('speed_m_s'), 2)} m/s held for "
        f"{_fmt(rule.get('min_duration_s'), 1)} s) while the arm moves toward the target; "
        f"{GRTJ_ALL_MOTION}: every frame while the arm moves toward the target, from the "
        "trial's first frame on (the earlier definition)."
    )


def _table_progress(metrics: Mapping[str, Any], sd: Mapping[str, Any] | None = None) -> str:
    """GrTj accuracy (%) on Table I's frames by trial progress: models × progress bins."""
    block = ((metrics.get("accuracy_by_progress") or {}).get("GrTj")) or {}
    acc: Mapping[str, Mapping[str, Any]] = block.get("accuracy") or {}
    if not acc:
        return ""
    acc_sd = (((sd or {}).get("accuracy_by_progress") or {}).get("GrTj") or {}).get(
        "accuracy"
    ) or {}
    bins = list(block.get("frames") or next(iter(acc.values())))

    def pct1(x: Any) -> str:
        v = _num(x)
        return "—" if not math.isfinite(v) else f"{100 * v:.1f}"

    rows = []
    for m in _models_in({"GrTj": acc}):
        cells = [
            _pm(pct1(acc[m].get(b)), (acc_sd.get(m) or {}).get(b), pct1)
            if sd
            else pct1(acc[m].get(b))
            for b in bins
        ]
        rows.append((m, cells, [""] * len(bins)))
    frames = block.get("frames") or {}
    rows.append(("frames", [_fmt(frames.get(b), 0) for b in bins], [""] * len(bins)))
    from_gesture = block.get("frames_from_gesture")
    if isinstance(from_gesture, Mapping):
        rows.append(
            ("frames from t = 0", [_fmt(from_gesture.get(b), 0) for b in bins], [""] * len(bins))
        )
    return (
        "<h3>GrTj accuracy by reach progress (%)</h3>"
        f"<p class='note'>{GRTJ_ALL_MOTION}: the GrTj frames while the arm moves, grouped by "
        "their place in the trial (0 = first frame, 1 = last); 'frames from t = 0' are "
        "those Table I's GrTj row counts. The first frames of a reach see the table from "
        "the resting posture, before the view depends on which object is the target: "
        "chance there is 25 %.</p>" + _table(["Model", *bins], rows)
    )


def _table_ece(
    block: Mapping[str, Mapping[str, Any]],
    *,
    row_prefix: str = "",
    sd: Mapping[str, Mapping[str, Any]] | None = None,
) -> str:
    """Rows ECE/MCE × model, columns test sets; lowest per column highlighted."""
    if not block:
        return '<p class="note">No results.</p>'
    sets = list(block)
    models = _models_in(block)
    rows = []
    for metric in ("ece", "mce"):
        grid = [[_num((block[ds].get(m) or {}).get(metric)) for ds in sets] for m in models]
        sds = [
            [((sd or {}).get(ds) or {}).get(m, {}).get(metric) if sd else None for ds in sets]
            for m in models
        ]
        classes_by_col = [
            _rank_classes([grid[i][j] for i in range(len(models))], higher_is_better=False)
            for j in range(len(sets))
        ]
        for i, m in enumerate(models):
            rows.append(
                (
                    f"{row_prefix}{metric.upper()} {m}",
                    [_pm(_fmt(v), e, _fmt) for v, e in zip(grid[i], sds[i], strict=True)],
                    [classes_by_col[j][i] for j in range(len(sets))],
                )
            )
    return _table(["", *sets], rows)


def _table_extra_sensing(metrics: Mapping[str, Any]) -> str:
    extra: Mapping[str, Mapping[str, Any]] = metrics.get("extra_sensing") or {}
    if not extra:
        return '<p class="note">No extra-sensing results.</p>'
    rows = []
    for ds, per in extra.items():
        for model, d in per.items():
            vals = [_num(d.get("image")), _num(d.get("image+velocity"))]
            rows.append(
                (
                    f"{ds} {model}",
                    [_pct(v) for v in vals],
                    _rank_classes(vals, higher_is_better=True),
                )
            )
    return _table(["", "image only (%)", "image + arm velocity (%)"], rows)


def _table_decision(metrics: Mapping[str, Any]) -> str:
    dec: Mapping[str, Mapping[str, Any]] = metrics.get("decision") or {}
    if not dec:
        return '<p class="note">No decision results.</p>'
    rows = []
    for ds, per in dec.items():
        for m in _models_in({ds: per}):
            d = per[m]
            rows.append(
                (
                    f"{ds} {m}",
                    [
                        _fmt(d.get("best_sr"), 3),
                        _fmt(d.get("best_sr_npc"), 2),
                        _fmt(d.get("best_sr_npc_lt2"), 3),
                        _fmt(d.get("best_sr_npc_lt2_theta"), 3),
                        _fmt(d.get("min_npc_with_action"), 2),
                    ],
                    [""] * 5,
                )
            )
    return _table(
        ["", "best SR", "NPC there", f"best SR, NPC<{NPC_LIMIT:g}", "θ there", "min NPC (acting)"],
        rows,
    )


_POSTHOC_TITLES = {
    "temperature": "Temperature scaling (T fitted on validation NLL)",
    "isotonic": "Isotonic regression of confidence → accuracy (PAV)",
    "calnet_entropy": "Calibration network fed predictive entropy only",
    "calnet_mutual_info": "Calibration network fed mutual information only",
    "calnet_data_uncertainty": "Calibration network fed data uncertainty only",
    "raw": "Uncalibrated top-label probability (max p* / max softmax)",
}

_FIGURE_CAPTIONS = {
    "fig4": "Fig. 4 — per-frame uncertainties, calibrated probability, correct/incorrect and "
    "camera-to-target distance along one Clean trial (segments shaded and lettered).",
    "fig5": "Fig. 5 — cumulative distribution of the calibrated probability per frame group.",
    "fig6": "Fig. 6 — cumulative distributions of the three uncertainty measures per group.",
    "fig7": "Fig. 7 — reliability diagrams (top) and confidence histograms (bottom).",
    "fig8": "Fig. 8 — success rate vs mean number of prediction changes (θ swept in steps "
    "of 0.002, grouped into NPC bins of width 0.5).",
    "robustness": "Corruption benchmark — accuracy, confident-error rate (θ = 0.5) and AUROC "
    "of p̂ for the errors against severity, evident frames of Clean and UfBg, one line per "
    "corruption.",
}

#: The corruption table's columns over the severities run: (summary key, header).
_ROBUSTNESS_COLUMNS = (
    ("accuracy", "acc"),
    ("ece", "ECE"),
    ("auroc", "AUROC"),
    ("confident_error@0.5", "conf. err. θ 0.5"),
    ("confident_error@0.8", "conf. err. θ 0.8"),
    ("acting@0.5", "acting θ 0.5"),
    ("gated", "gated"),
)
#: ... and over the harsh severities 4–5 beside them.
_ROBUSTNESS_HARSH_COLUMNS = (
    ("accuracy", "acc, sev. 4–5"),
    ("confident_error@0.5", "conf. err. θ 0.5, sev. 4–5"),
    ("acting@0.5", "acting θ 0.5, sev. 4–5"),
)

#: The corruption section's heading (the report opens with it beside Tables I–II).
ROBUSTNESS_HEADING = "Corruption benchmark (Clean, UfBg)"


def _table_robustness(metrics: Mapping[str, Any], sd: Mapping[str, Any] | None = None) -> str:
    """The corruption benchmark: per model and corruption, the mean over the test sets and
    the severities run (``none``: as rendered), and the harsh severities 4–5 beside it;
    with ``sd`` (the seed summary) each number ± its standard deviation over the seeds."""
    block: Mapping[str, Any] = metrics.get("robustness") or {}
    models: Mapping[str, Any] = block.get("models") or {}
    if not models:
        return '<p class="note">No corruption benchmark in this run.</p>'
    models_sd: Mapping[str, Any] = ((sd or {}).get("robustness") or {}).get("models") or {}
    sample = block.get("sample") or {}
    sev = ", ".join(map(str, block.get("severities") or []))

    def count(x: Any) -> str:
        v = _num(x)
        return str(round(v)) if math.isfinite(v) else "—"

    frames = "; ".join(
        f"{html.escape(str(k))}: {count(v.get('trials'))} of {count(v.get('of_trials'))} "
        f"trials, {count(v.get('evident_frames'))} evident frames"
        for k, v in sample.items()
    )
    out = [
        f"<p class='note'>Evident frames; mean over the test sets and severities {sev} "
        "(none: as rendered; sev. 4–5: the harsh severities, where run). Confident errors: "
        "wrong with p̂ ≥ θ; acting: right with p̂ ≥ θ; both count only the frames within the "
        "run's feature-density gate, and both are shares of all frames; gated: the share "
        f"the gate holds back (0 without a gate). Sample — {frames}.</p>"
    ]
    header = [
        "",
        *(h for _, h in _ROBUSTNESS_COLUMNS),
        *(h for _, h in _ROBUSTNESS_HARSH_COLUMNS),
    ]

    def cell(row: Mapping[str, Any], row_sd: Mapping[str, Any], key: str) -> str:
        text = _fmt(row.get(key), 3)
        return _pm(text, row_sd.get(key), lambda v: _fmt(v, 3)) if sd else text

    for model, rows in models.items():
        table_rows = []
        for name, row in rows.items():
            row_sd = (models_sd.get(model) or {}).get(name) or {}
            cells = [cell(row, row_sd, k) for k, _ in _ROBUSTNESS_COLUMNS]
            harsh, harsh_sd = row.get("harsh") or {}, row_sd.get("harsh") or {}
            cells += [cell(harsh, harsh_sd, k) for k, _ in _ROBUSTNESS_HARSH_COLUMNS]
            table_rows.append((f"{model} — {name}", cells, [""] * len(cells)))
        out.append(_table(header, table_rows))
    return "".join(out)


def _robustness_section(
    metrics: Mapping[str, Any],
    sd: Mapping[str, Any] | None = None,
    figure: bytes | None = None,
) -> list[str]:
    """The corruption benchmark's heading, table and (when given) its figure."""
    out = [f"<h2>{html.escape(ROBUSTNESS_HEADING)}</h2>", _table_robustness(metrics, sd)]
    if figure is not None:
        out.append(_figure_html("robustness", figure))
    return out


def _figure_html(name: str, png: bytes) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    caption = _FIGURE_CAPTIONS.get(name.split("_")[0], name)
    if name not in _FIGURE_CAPTIONS and "_" in name:
        caption = f"{caption} ({name.split('_', 1)[1]})"
    return (
        f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{b64}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _table_artifacts(metrics: Mapping[str, Any], sd: Mapping[str, Any] | None = None) -> str:
    block: Mapping[str, Mapping[str, Any]] = metrics.get("uncertainty_by_artifact") or {}
    block_sd: Mapping[str, Any] = (sd or {}).get("uncertainty_by_artifact") or {}
    models = [m for m in BAYESIAN_MODELS if m in block]
    if not models:
        return '<p class="note">No per-artifact results.</p>'
    rows = []
    for m in models:
        for row, vals in block[m].items():
            cells = []
            for measure in ("entropy", "mutual_info", "data_uncertainty"):
                e = ((block_sd.get(m) or {}).get(row) or {}).get(measure) if sd else None
                cells.append(_pm(_fmt(vals.get(measure)), e, _fmt))
            cells.append(str(int(_nan_to(_num(vals.get("n")), 0))))
            rows.append((f"{m} — {row}", cells, [""] * 4))
    return _table(["", "entropy (nats)", "MI (nats)", "data unc. σ²", "frames"], rows)


def _table_claims(claims: Sequence[Mapping[str, Any]]) -> str:
    """One row per finding: PASS/FAIL, the deciding margin, evidence folded away."""
    out = [
        "<table><tr><th class='label'>Finding</th><th>Result</th><th>Seeds</th>"
        "<th class='label'>Deciding number (&gt; 0 holds)</th><th class='label'>Evidence</th></tr>"
    ]
    for c in claims:
        cls, word = ("pass", "PASS") if c["passed"] else ("fail", "FAIL")
        seeds = f"{c['seeds_held']}/{c['seeds']}" if "seeds" in c else "1 run"
        m, e = _num(c.get("margin_mean")), _num(c.get("margin_sd"))
        num = "—" if not math.isfinite(m) else f"{m:+.4f}" + (f" ± {e:.4f}" if "seeds" in c else "")
        out.append(
            f"<tr><td class='label'>{html.escape(str(c['name']))}</td><td class='{cls}'>{word}</td>"
            f"<td>{seeds}</td><td class='label'>{html.escape(num)}<br><span class='note'>"
            f"{html.escape(str(c.get('margin_name', '')))}</span></td>"
            f"<td class='label'><details><summary>numbers</summary>"
            f"{html.escape(str(c.get('evidence', '')))}</details></td></tr>"
        )
    out.append("</table>")
    return "".join(out)


def _single_run_claims(metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
    margins = claim_margins(metrics)
    return [
        {
            "name": c.name,
            "passed": c.passed,
            "evidence": c.evidence,
            "margin_name": name,
            "margin_mean": value,
        }
        for c, (name, value) in zip(check_claims(metrics), margins, strict=True)
    ]


def _head(title: str) -> list[str]:
    return [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<p class='note'>Reproduction of the evaluation in Zhong et al. (2020), Section IV, "
        "on the MuJoCo simulator. Everything below is computed from <code>metrics.json</code> "
        "beside this file.</p>",
    ]


def _tables_i_ii(
    metrics: Mapping[str, Any], sd: Mapping[str, Any] | None, n_bins: Any
) -> list[str]:
    return [
        "<h2>Table I — target recognition accuracy (%)</h2>",
        "<p class='note'>Synthetic sets: evident frames only. "
        + html.escape(_grtj_note(metrics))
        + " Highest per row in blue, second in green.</p>",
        _table_accuracy(metrics, sd),
        _table_progress(metrics, sd),
        "<h2>Table II — ECE and MCE</h2>",
        f"<p class='note'>Equal-width bins, K = {html.escape(str(n_bins))}, intervals "
        "((k−1)/K, k/K]; all frames (ambiguous and evident). BMLP/BGRU: calibration-network "
        "probability; MLP/GRU: max softmax. Lowest per column in blue, second in green.</p>",
        _table_ece(
            metrics.get("calibration") or {}, sd=(sd or {}).get("calibration") if sd else None
        ),
    ]


def render_html(metrics: Mapping[str, Any], figures: Mapping[str, bytes] | None = None) -> str:
    """The whole report as one HTML string (figures given as PNG bytes by name).

    Order: Tables I–II and beside them the corruption benchmark (its table and figure),
    the claims (one compact pass/fail table), data uncertainty per artifact, the other
    tables, the other figures, and last the run's settings and versions.
    """
    run = metrics.get("run") or {}
    n_bins = run.get("n_bins", 10)
    out = _head("Grasp Console — evaluation report")
    notes = metrics.get("notes") or []
    if notes:
        out.append(
            "<ul class='note'>"
            + "".join(f"<li>{html.escape(str(n))}</li>" for n in notes)
            + "</ul>"
        )
    figures = dict(figures or {})
    out += _tables_i_ii(metrics, None, n_bins)
    out += _robustness_section(metrics, figure=figures.pop("robustness", None))
    out += ["<h2>The paper's findings</h2>", _table_claims(_single_run_claims(metrics))]
    out += [
        "<h2>Uncertainty by artifact (Noisy set)</h2>",
        "<p class='note'>Mean over frames. Data uncertainty is the mean σ² of the aleatoric "
        "head (logit units²); the paper (Fig. 4) has it rise on noisy frames.</p>",
        _table_artifacts(metrics),
        "<h2>Beyond the paper — other calibrators</h2>",
        "<p class='note'>Each fitted on the same validation split as the calibration network.</p>",
    ]
    posthoc: Mapping[str, Any] = metrics.get("posthoc") or {}
    for method, block in posthoc.items():
        out.append(f"<h3>{html.escape(_POSTHOC_TITLES.get(method, method))}</h3>")
        out.append(_table_ece(block))
    if not posthoc:
        out.append("<p class='note'>No post-hoc results.</p>")
    out += [
        "<h2>Extra sensing — arm velocity with the image features (GrTj accuracy, %)</h2>",
        _table_extra_sensing(metrics),
        "<h2>Decision making</h2>",
        _table_decision(metrics),
        "<h2>Figures</h2>",
    ]
    for name, png in figures.items():
        out.append(_figure_html(name, png))
    out.append("<h2>Run settings and versions</h2><pre>" + html.escape(_run_text(run)) + "</pre>")
    out.append("</body></html>")
    return "\n".join(out)


def render_seed_summary(summary: Mapping[str, Any]) -> str:
    """The report over several seeds: Tables I–II, the corruption benchmark and the
    claims as mean ± sd."""
    mean, sd = summary.get("mean") or {}, summary.get("sd") or {}
    seeds = summary.get("seeds") or []
    out = _head(f"Grasp Console — evaluation over {len(seeds)} seeds")
    out.append(
        "<p class='note'>Mean ± sample standard deviation over the seeds "
        f"{html.escape(', '.join(map(str, seeds)))} (training and MC-mask seeds; one shared "
        "dataset). A finding passes when it holds on the seed means; <em>Seeds</em> counts the "
        "seeds in which it held on its own.</p>"
    )
    out += _tables_i_ii(mean, sd, (summary.get("run") or {}).get("n_bins", 10))
    out += _robustness_section(mean, sd)
    out += ["<h2>The paper's findings</h2>", _table_claims(summary.get("claims") or [])]
    out += ["<h2>Uncertainty by artifact (Noisy set)</h2>", _table_artifacts(mean, sd)]
    out += [
        "<h2>Ablation — what the calibration network gains (ECE, mean ± sd)</h2>",
        "<p class='note'>The same validation split fits every calibrator: max p* as is, "
        "temperature scaling, isotonic regression, and the calibration network fed only one "
        "of the three uncertainties. Where the ECE finding fails, these rows say whether the "
        "uncertainties or the baselines' own calibration decide it.</p>",
    ]
    posthoc: Mapping[str, Any] = mean.get("posthoc") or {}
    posthoc_sd: Mapping[str, Any] = sd.get("posthoc") or {}
    for method, block in posthoc.items():
        out.append(f"<h3>{html.escape(_POSTHOC_TITLES.get(method, method))}</h3>")
        out.append(_table_ece(block, sd=posthoc_sd.get(method)))
    out += ["<h2>Decision making (seed means)</h2>", _table_decision(mean)]
    links = "".join(
        f"<li><a href='{html.escape(str(p))}'>{html.escape(str(p))}</a></li>"
        for p in (summary.get("reports") or [])
    )
    out.append(f"<h2>Per-seed reports</h2><ul>{links}</ul>")
    out.append(
        "<h2>Run settings and versions</h2><pre>"
        + html.escape(_run_text(summary.get("run") or {}))
        + "</pre></body></html>"
    )
    return "\n".join(out)


def _run_text(run: Mapping[str, Any]) -> str:
    lines = []
    for k in sorted(run):
        v = run[k]
        if isinstance(v, Mapping):
            lines.append(f"{k}:")
            lines += [f"  {kk}: {v[kk]}" for kk in sorted(v)]
        else:
            lines.append(f"{k}: {v}")
    return "\n".join(lines) if lines else "(no run information)"


def write_report(
    out_dir: Path,
    metrics: Mapping[str, Any],
    figures: Mapping[str, Path] | None = None,
) -> tuple[Path, Path]:
    """Write ``metrics.json`` (with the claims and figure file names added) and
    ``report.html`` into ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    figs = dict(figures or {})
    pngs = {name: Path(p).read_bytes() for name, p in figs.items()}
    metrics = canonical_order(metrics)
    claims = check_claims(metrics)
    doc = dict(metrics)
    doc.setdefault("schema_version", SCHEMA_VERSION)
    margins = claim_margins(metrics)
    doc["claims"] = [
        {"name": c.name, "passed": c.passed, "evidence": c.evidence, "margin": value}
        for c, (_, value) in zip(claims, margins, strict=True)
    ]
    doc["figures"] = {name: Path(p).name for name, p in figs.items()}
    metrics_path = out_dir / "metrics.json"
    report_path = out_dir / "report.html"
    write_json_atomic(metrics_path, jsonable(doc))
    write_bytes_atomic(report_path, render_html(doc, pngs).encode("utf-8"))
    return metrics_path, report_path
