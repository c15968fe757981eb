"""The paper's figures as PNG files (matplotlib, Agg backend, no display needed).

Each function takes plain arrays / dicts and an output path, writes one PNG of exactly
``size_px`` pixels (no tight bounding box, so the size is predictable), and returns the
path. The file is written atomically: an interrupted run never leaves half a PNG.

* :func:`plot_trial_trace` — Fig. 4: per-frame uncertainties, calibrated probability,
  correct/incorrect and camera-to-target distance along one trial, segments shaded.
* :func:`plot_cdf_grid` — Figs. 5–6: cumulative distributions per frame group
  (Evident, Noisy, UfBg, UdTg, Ambiguous), one panel per (row, column).
* :func:`plot_reliability` — Fig. 7: reliability diagrams over confidence histograms.
* :func:`plot_sr_npc` — Fig. 8: SR vs NPC curves per model, one panel per test set.
* :func:`plot_robustness` — the corruption benchmark: accuracy and confident-error rate
  against severity, one line per corruption, one row of panels per model.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from core.atomic import write_bytes_atomic
from models.metrics.classification import ReliabilityBins, ecdf
from models.metrics.decision import BinnedCurve

__all__ = [
    "DPI",
    "GROUP_ORDER",
    "plot_cdf_grid",
    "plot_reliability",
    "plot_robustness",
    "plot_sr_npc",
    "plot_trial_trace",
]

DPI = 100
GROUP_ORDER = ("Evident", "Noisy", "UfBg", "UdTg", "Ambiguous")
_GROUP_COLORS = {
    "Evident": "#1f77b4",
    "Noisy": "#ff7f0e",
    "UfBg": "#2ca02c",
    "UdTg": "#9467bd",
    "Ambiguous": "#d62728",
}
_SEGMENT_COLORS = {
    "A": "#fde0dd",
    "B": "#e0ecf4",
    "C": "#fff7bc",
    "D": "#e5f5e0",
    "E": "#c7e9c0",
    "F": "#efedf5",
}
_MODEL_STYLES = {
    "BMLP": ("#1f77b4", "-"),
    "BGRU": ("#d62728", "-"),
    "MLP": ("#1f77b4", "--"),
    "GRU": ("#d62728", "--"),
}


def _figure(size_px: tuple[int, int]) -> Figure:
    w, h = size_px
    if w < 50 or h < 50:
        raise ValueError(f"figure size must be at least 50×50 pixels; got {size_px}")
    return plt.figure(figsize=(w / DPI, h / DPI), dpi=DPI)


def _save(fig: Figure, path: Path) -> Path:
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI)
    finally:
        plt.close(fig)
    path = Path(path)
    write_bytes_atomic(path, buf.getvalue())
    return path


def _segment_runs(segments: Sequence[str]) -> list[tuple[int, int, str]]:
    """Contiguous runs ``(start, end_exclusive, letter)`` of equal segment labels."""
    runs: list[tuple[int, int, str]] = []
    start = 0
    for i in range(1, len(segments) + 1):
        if i == len(segments) or segments[i] != segments[start]:
            runs.append((start, i, str(segments[start])))
            start = i
    return runs


def plot_trial_trace(
    path: Path,
    *,
    entropy: ArrayLike,
    mutual_info: ArrayLike,
    data_uncertainty: ArrayLike,
    p_calibrated: ArrayLike,
    correct: ArrayLike,
    distance: ArrayLike,
    segments: Sequence[str] | None = None,
    title: str = "",
    size_px: tuple[int, int] = (1000, 1100),
) -> Path:
    """Fig. 4: six stacked per-frame rows sharing the frame axis."""
    rows: list[tuple[str, np.ndarray]] = [
        ("entropy", np.asarray(entropy, dtype=float)),
        ("mutual info", np.asarray(mutual_info, dtype=float)),
        ("data unc.", np.asarray(data_uncertainty, dtype=float)),
        ("calibrated p", np.asarray(p_calibrated, dtype=float)),
        ("correct", np.asarray(correct, dtype=float)),
        ("distance (m)", np.asarray(distance, dtype=float)),
    ]
    n = len(rows[0][1])
    if any(len(v) != n for _, v in rows) or (segments is not None and len(segments) != n):
        raise ValueError("all per-frame arrays (and segments) must have the same length")
    frames = np.arange(n)
    fig = _figure(size_px)
    axes = fig.subplots(len(rows), 1, sharex=True)
    runs = _segment_runs(list(segments)) if segments is not None else []
    for k, (ax, (label, values)) in enumerate(zip(axes, rows, strict=True)):
        for s, e, letter in runs:
            ax.axvspan(s - 0.5, e - 0.5, color=_SEGMENT_COLORS.get(letter, "#eeeeee"), lw=0)
            if k == 0:
                ax.text(
                    (s + e - 1) / 2,
                    1.02,
                    letter,
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=9,
                )
        if label == "correct":
            ok = values > 0.5
            ax.scatter(frames[ok], values[ok], s=6, c="#2ca02c", label="correct")
            ax.scatter(frames[~ok], values[~ok], s=6, c="#d62728", label="incorrect")
            ax.set_ylim(-0.2, 1.2)
            ax.set_yticks([0, 1])
        else:
            ax.scatter(frames, values, s=4, c="#333333")
            if label == "calibrated p":
                ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("frame")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.93, bottom=0.05, hspace=0.25)
    return _save(fig, path)


def plot_cdf_grid(
    path: Path,
    data: Mapping[str, Mapping[str, Mapping[str, ArrayLike]]],
    *,
    title: str = "",
    size_px: tuple[int, int] | None = None,
) -> Path:
    """Figs. 5–6: ``data[row][column][group] -> values``; one CDF per group per panel.

    Fig. 5 is one row ("calibrated probability") with a column per model; Fig. 6 has a
    row per uncertainty measure. Groups are drawn in :data:`GROUP_ORDER` when named so;
    an empty group is listed in the legend with ``n=0``.
    """
    row_names = list(data)
    col_names = sorted({c for r in data.values() for c in r}, key=_model_key)
    if not row_names or not col_names:
        raise ValueError("plot_cdf_grid needs at least one row and one column")
    if size_px is None:
        size_px = (420 * len(col_names) + 60, 300 * len(row_names) + 60)
    fig = _figure(size_px)
    axes = np.atleast_2d(fig.subplots(len(row_names), len(col_names), squeeze=False))
    for i, row in enumerate(row_names):
        for j, col in enumerate(col_names):
            ax = axes[i, j]
            groups = data[row].get(col, {})
            for g in sorted(groups, key=_group_key):
                x, y = ecdf(np.asarray(groups[g], dtype=float))
                color = _GROUP_COLORS.get(g)
                if x.size:
                    ax.step(x, y, where="post", label=f"{g} (n={x.size})", color=color)
                else:
                    ax.plot([], [], label=f"{g} (n=0)", color=color)
            ax.set_ylim(0, 1.02)
            ax.set_xlabel(row, fontsize=8)
            ax.set_ylabel("fraction of frames ≤ x", fontsize=8)
            ax.set_title(col, fontsize=9)
            ax.tick_params(labelsize=7)
            if groups:
                ax.legend(fontsize=7, loc="lower right")
            else:
                ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_reliability(
    path: Path,
    panels: Mapping[str, ReliabilityBins],
    *,
    title: str = "",
    size_px: tuple[int, int] | None = None,
) -> Path:
    """Fig. 7: per panel, the reliability diagram (top) over the confidence histogram."""
    names = list(panels)
    if not names:
        raise ValueError("plot_reliability needs at least one panel")
    if size_px is None:
        size_px = (380 * len(names) + 60, 640)
    fig = _figure(size_px)
    axes = fig.subplots(2, len(names), squeeze=False, gridspec_kw={"height_ratios": [2, 1]})
    for j, name in enumerate(names):
        rb = panels[name]
        lo, hi = rb.edges[:-1], rb.edges[1:]
        width = hi - lo
        filled = rb.counts > 0
        top, bottom = axes[0, j], axes[1, j]
        top.bar(
            lo[filled],
            rb.accuracy[filled],
            width=width[filled],
            align="edge",
            color="#1f77b4",
            edgecolor="k",
            lw=0.5,
            label="accuracy",
        )
        # The gap between the diagonal and each bar's height.
        top.bar(
            lo[filled],
            rb.confidence[filled] - rb.accuracy[filled],
            width=width[filled],
            bottom=rb.accuracy[filled],
            align="edge",
            color="#d62728",
            alpha=0.3,
            edgecolor="#d62728",
            lw=0.5,
            label="gap to confidence",
        )
        top.plot([0, 1], [0, 1], "k--", lw=1)
        top.set_xlim(0, 1)
        top.set_ylim(0, 1)
        top.set_title(f"{name}\nECE {rb.ece:.4f}  MCE {rb.mce:.4f}", fontsize=9)
        top.set_ylabel("accuracy", fontsize=8)
        top.legend(fontsize=7, loc="upper left")
        frac = rb.counts / max(rb.total, 1)
        bottom.bar(lo, frac, width=width, align="edge", color="#7f7f7f", edgecolor="k", lw=0.5)
        bottom.set_xlim(0, 1)
        bottom.set_xlabel("confidence", fontsize=8)
        bottom.set_ylabel("fraction of frames", fontsize=8)
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_sr_npc(
    path: Path,
    panels: Mapping[str, Mapping[str, BinnedCurve]],
    *,
    title: str = "",
    size_px: tuple[int, int] | None = None,
) -> Path:
    """Fig. 8: ``panels[test_set][model] -> BinnedCurve``; SR vs NPC, gaps left open."""
    names = list(panels)
    if not names:
        raise ValueError("plot_sr_npc needs at least one panel")
    if size_px is None:
        size_px = (380 * len(names) + 60, 380)
    fig = _figure(size_px)
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    for ax, name in zip(axes, names, strict=True):
        for model in sorted(panels[name], key=_model_key):
            c = panels[name][model]
            color, ls = _MODEL_STYLES.get(model, (None, "-"))
            # NaN entries break the line: the paper's "gaps".
            ax.plot(c.npc, c.sr, ls, marker=".", ms=3, color=color, label=model)
        ax.set_xlim(0, float(next(iter(panels[name].values())).edges[-1]) if panels[name] else 30)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("NPC (mean prediction changes per trial)", fontsize=8)
        ax.set_ylabel("SR", fontsize=8)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_robustness(
    path: Path,
    summary: Mapping[str, Any],
    *,
    metrics: Sequence[tuple[str, str]] = (
        ("accuracy", "accuracy"),
        ("confident_error@0.5", "confident errors, θ = 0.5"),
        ("auroc", "AUROC of p̂ for errors"),
    ),
    size_px: tuple[int, int] | None = None,
) -> Path:
    """The corruption benchmark (``models.experiment.robustness.summarize``): per model
    (rows) and metric (columns), the metric against severity (0 = as rendered), one line
    per corruption."""
    models = list(summary.get("models") or {})
    if not models:
        raise ValueError("plot_robustness needs at least one model")
    if size_px is None:
        size_px = (330 * len(metrics) + 160, 280 * len(models) + 40)
    fig = _figure(size_px)
    axes = fig.subplots(len(models), len(metrics), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for r, model in enumerate(models):
        rows = summary["models"][model]
        clean = (rows.get("none") or {}).get("by_severity", {}).get("0", {})
        names = [c for c in rows if c != "none"]
        for c_idx, (key, label) in enumerate(metrics):
            ax = axes[r][c_idx]
            for i, name in enumerate(names):
                by_sev = rows[name].get("by_severity") or {}
                sev = sorted(int(k) for k in by_sev)
                xs = [0, *sev]
                ys = [_nan(clean.get(key)), *(_nan(by_sev[str(k)].get(key)) for k in sev)]
                ax.plot(xs, ys, "-", marker=".", ms=4, color=cmap(i % 20), label=name)
            ax.set_xlim(-0.2, 5.2)
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("severity (0 = as rendered)", fontsize=8)
            ax.set_title(f"{model} — {label}", fontsize=9)
            ax.tick_params(labelsize=7)
        axes[r][-1].legend(fontsize=6, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    return _save(fig, path)


def _nan(x: Any) -> float:
    return float(x) if isinstance(x, int | float) else float("nan")


def _model_key(name: str) -> tuple[int, str]:
    order = list(_MODEL_STYLES)
    return (order.index(name) if name in order else len(order), name)


def _group_key(name: str) -> tuple[int, str]:
    return (GROUP_ORDER.index(name) if name in GROUP_ORDER else len(GROUP_ORDER), name)
