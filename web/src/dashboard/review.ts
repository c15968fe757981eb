// A session's recording on one time axis: the camera frame at the scrub position, p̂ and
// the three uncertainties, the wrist (commanded and actual), autonomy, key presses and
// the study marks; a download link for the MCAP file (docs/recording.md).

import uPlot from "uplot";
import { byTestId, fmt, setText } from "../dom";
import { el } from "../common/el";
import { api } from "../common/study";
import type { RecordingTimeline, SessionDetail } from "../generated/protocol";

/** Index of the last ``ts[i] <= t`` (-1 when none). */
export function lastAtOrBefore(ts: readonly number[], t: number): number {
  let lo = 0;
  let hi = ts.length - 1;
  let got = -1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if ((ts[mid] ?? Infinity) <= t) {
      got = mid;
      lo = mid + 1;
    } else hi = mid - 1;
  }
  return got;
}

const KEY_NAMES: Record<string, string> = { left: "←", right: "→", space: "space" };

/** A recorded operator message in the words of the console page. */
export function keyWords(type: string, key: string | null): string {
  const k = key === null ? "" : (KEY_NAMES[key] ?? key);
  switch (type) {
    case "keydown":
      return `${k} pressed`;
    case "keyup":
      return `${k} released`;
    case "release_all":
      return "every key let go (focus lost or reconnect)";
    case "estop":
      return "emergency stop";
    case "rearm":
      return "re-armed";
    default:
      return `${type} ${k}`.trim();
  }
}

const AUTONOMY_COLORS: Record<string, string> = {
  active: "rgba(16,185,129,0.18)",
  suspended: "rgba(245,158,11,0.18)",
  blocked: "rgba(239,68,68,0.14)",
};

export class RecordingReview {
  private plot: uPlot | null = null;
  private tl: RecordingTimeline | null = null;
  private sessionId = 0;
  private n = 0;
  private t = 0;
  private readonly host = byTestId("rec-review");
  private readonly chart = byTestId("rec-chart");
  private readonly scrub = byTestId<HTMLInputElement>("rec-scrub");
  private readonly img = byTestId<HTMLImageElement>("rec-frame");
  private readonly readout = byTestId("rec-readout");
  private readonly download = byTestId<HTMLAnchorElement>("rec-download");
  private readonly picker = byTestId<HTMLSelectElement>("rec-pick");

  constructor() {
    this.scrub.addEventListener("input", () => this.seek(Number(this.scrub.value)));
    // The arrow keys step one camera frame (frames are not evenly spaced, so no slider
    // step fits them); dragging and Home/End stay continuous.
    this.scrub.addEventListener("keydown", (ev) => {
      const dir = { ArrowRight: 1, ArrowUp: 1, ArrowLeft: -1, ArrowDown: -1 }[ev.key];
      if (dir === undefined || this.tl === null) return;
      ev.preventDefault();
      const t = this.stepFrame(dir);
      this.scrub.value = String(t);
      this.seek(t);
    });
    this.picker.addEventListener("change", () => void this.load(Number(this.picker.value)));
  }

  async show(s: SessionDetail): Promise<void> {
    this.sessionId = s.id;
    const files = s.recordings ?? [];
    this.host.hidden = files.length === 0;
    this.host.dataset["ready"] = "false";
    if (files.length === 0) return;
    this.picker.replaceChildren(
      ...files.map((f, i) => {
        const o = el("option", { text: `${i + 1}: ${f}` });
        o.value = String(i);
        return o;
      }),
    );
    this.picker.hidden = files.length < 2;
    await this.load(files.length - 1);
  }

  private async load(n: number): Promise<void> {
    this.n = n;
    this.picker.value = String(n);
    this.download.href = `/api/sessions/${this.sessionId}/recordings/${n}`;
    this.download.download = "";
    let tl: RecordingTimeline;
    try {
      tl = await api.timeline(this.sessionId, n);
    } catch (e) {
      setText(this.readout, `recording unavailable: ${e instanceof Error ? e.message : String(e)}`);
      return;
    }
    this.tl = tl;
    this.download.download = tl.file;
    this.host.dataset["frames"] = String(tl.frames.length);
    this.host.dataset["keys"] = String(tl.keys.length);
    this.host.dataset["marks"] = String(tl.marks.length);
    this.host.dataset["undoneMarks"] = String(tl.undone_marks.length);
    this.host.dataset["countingErrors"] = String(tl.counting_errors.length);
    this.host.dataset["complete"] = String(tl.complete);
    this.scrub.min = "0";
    this.scrub.max = String(tl.duration_s);
    this.scrub.step = "any";
    this.drawChart(tl);
    this.host.dataset["ready"] = "true";
    this.seek(0);
  }

  private drawChart(tl: RecordingTimeline): void {
    this.plot?.destroy();
    // One x axis for both series sets: the estimate times, with the wrist sampled there.
    const xs = tl.estimate.t;
    const wi = xs.map((t) => lastAtOrBefore(tl.wrist.t, t));
    const cmd = wi.map((i) => (i >= 0 ? (tl.wrist.commanded[i] ?? null) : null));
    const act = wi.map((i) => (i >= 0 ? (tl.wrist.actual[i] ?? null) : null));
    const muted = getComputedStyle(document.documentElement).getPropertyValue("--muted").trim() || "#8a94a6";
    const grid = { stroke: "rgba(128,128,128,0.18)", width: 1 };
    const review = this;
    this.plot = new uPlot(
      {
        width: Math.max(300, this.chart.clientWidth),
        height: 260,
        legend: { show: true, live: false },
        cursor: { drag: { x: false, y: false } },
        // p̂ is in [0, 1]; entropy reaches ln K (1.39 nats for four classes)
        scales: {
          x: { time: false },
          y: { range: (_u, _min, max) => [0, Math.max(1.05, max * 1.05)] },
          deg: { range: [-95, 95] },
        },
        axes: [
          { stroke: muted, grid, ticks: grid, values: (_u, s) => s.map((v) => `${Number(v.toFixed(1))} s`) },
          { stroke: muted, grid, ticks: grid, scale: "y", label: "probability p̂ · uncertainty (nats)", size: 44 },
          { stroke: muted, scale: "deg", side: 1, grid: { show: false }, label: "wrist °", size: 44 },
        ],
        series: [
          {},
          { label: "p̂", stroke: "#10b981", width: 2, scale: "y", points: { show: false } },
          { label: "entropy", stroke: "#3b82f6", width: 1.2, scale: "y", points: { show: false } },
          { label: "mutual info", stroke: "#f59e0b", width: 1.2, scale: "y", points: { show: false } },
          { label: "data unc.", stroke: "#a855f7", width: 1.2, scale: "y", points: { show: false } },
          { label: "wrist cmd", stroke: "#64748b", width: 1.5, dash: [5, 3], scale: "deg", points: { show: false } },
          { label: "wrist actual", stroke: "#0f172a", width: 1.5, scale: "deg", points: { show: false } },
        ],
        hooks: {
          drawClear: [
            (u) => {
              // autonomy state as background bands
              const ctx = u.ctx;
              const top = u.bbox.top;
              const h = u.bbox.height;
              tl.autonomy.forEach((a, i) => {
                const color = AUTONOMY_COLORS[a.state];
                if (color === undefined) return;
                const end = tl.autonomy[i + 1]?.t ?? tl.duration_s;
                const x0 = u.valToPos(a.t, "x", true);
                const x1 = u.valToPos(end, "x", true);
                ctx.fillStyle = color;
                ctx.fillRect(x0, top, Math.max(1, x1 - x0), h);
              });
            },
          ],
          draw: [
            (u) => {
              const ctx = u.ctx;
              ctx.save();
              const top = u.bbox.top;
              const bottom = top + u.bbox.height;
              const vline = (t: number): void => {
                const x = u.valToPos(t, "x", true);
                ctx.beginPath();
                ctx.moveTo(x, top);
                ctx.lineTo(x, bottom);
                ctx.stroke();
              };
              // undone marks: faint grey dots, so a reviewer sees the correction
              ctx.lineWidth = 1;
              ctx.strokeStyle = "rgba(128,128,128,0.45)";
              ctx.setLineDash([1, 4]);
              for (const m of tl.undone_marks) vline(m.t);
              // the session's marks (after undo): red dashes, as in the detail chart
              ctx.strokeStyle = "#ef4444";
              ctx.setLineDash([4, 4]);
              for (const m of tl.marks) vline(m.t);
              ctx.setLineDash([]);
              // counting errors: amber triangles along the top
              ctx.fillStyle = "#f59e0b";
              for (const c of tl.counting_errors) {
                const x = u.valToPos(c.t, "x", true);
                ctx.beginPath();
                ctx.moveTo(x - 4, top);
                ctx.lineTo(x + 4, top);
                ctx.lineTo(x, top + 7);
                ctx.fill();
              }
              ctx.fillStyle = "#3b82f6";
              for (const k of tl.keys) {
                if (k.type !== "keydown") continue;
                const x = u.valToPos(k.t, "x", true);
                ctx.fillRect(x - 1, bottom - 8, 3, 8);
              }
              const x = u.valToPos(review.t, "x", true);
              ctx.strokeStyle = "#111827";
              ctx.lineWidth = 2;
              ctx.beginPath();
              ctx.moveTo(x, top);
              ctx.lineTo(x, bottom);
              ctx.stroke();
              ctx.restore();
            },
          ],
        },
      },
      [xs, tl.estimate.p, tl.estimate.entropy, tl.estimate.mutual_info, tl.estimate.data_uncertainty, cmd, act],
      this.chart,
    );
    this.plot.over.addEventListener("click", (ev) => {
      const u = this.plot;
      if (u === null) return;
      const t = u.posToVal(ev.offsetX, "x");
      this.scrub.value = String(t);
      this.seek(t);
    });
  }

  /** The time of the camera frame ``dir`` (±1) frames from the one shown. */
  private stepFrame(dir: number): number {
    const frames = this.tl?.frames ?? [];
    if (frames.length === 0) return this.t;
    const shown = Math.max(0, lastAtOrBefore(frames, this.t)); // before the first: the first
    const next = Math.min(frames.length - 1, Math.max(0, shown + dir));
    return frames[next] ?? this.t;
  }

  /** Show everything at ``t`` seconds into the recording. */
  seek(t: number): void {
    const tl = this.tl;
    if (tl === null) return;
    this.t = Math.min(Math.max(0, t), tl.duration_s);
    const fi = lastAtOrBefore(tl.frames, this.t);
    const ft = fi >= 0 ? (tl.frames[fi] ?? 0) : (tl.frames[0] ?? 0);
    const src = `/api/sessions/${this.sessionId}/recordings/${this.n}/frame?t=${ft}`;
    if (this.img.dataset["t"] !== String(ft)) {
      this.img.dataset["t"] = String(ft);
      this.img.src = src;
    }
    const ei = lastAtOrBefore(tl.estimate.t, this.t);
    const wi = lastAtOrBefore(tl.wrist.t, this.t);
    const ai = lastAtOrBefore(
      tl.autonomy.map((a) => a.t),
      this.t,
    );
    const ki = lastAtOrBefore(
      tl.keys.map((k) => k.t),
      this.t,
    );
    const e = tl.estimate;
    const p = ei >= 0 ? (e.p[ei] ?? null) : null;
    const a = ai >= 0 ? tl.autonomy[ai] : undefined;
    const k = ki >= 0 ? tl.keys[ki] : undefined;
    this.host.dataset["t"] = this.t.toFixed(3);
    this.host.dataset["frameT"] = String(ft);
    this.host.dataset["p"] = p === null ? "" : String(p);
    this.host.dataset["autonomy"] = a?.state ?? "";
    this.readout.replaceChildren(
      el("span", { testid: "rec-t", text: `${this.t.toFixed(2)} s` }),
      el("span", { testid: "rec-target", text: `target ${ei >= 0 ? (e.target[ei] ?? "–") : "–"}` }),
      el("span", { testid: "rec-p", text: `p̂ ${fmt(p, 2)}`, title: "calibrated probability that the target is right (0–1)" }),
      el("span", {
        text: `entropy ${fmt(ei >= 0 ? (e.entropy[ei] ?? null) : null, 2)} nats`,
        title: "predictive entropy: overall uncertainty, in nats (0 = certain)",
      }),
      el("span", {
        text: `mutual info ${fmt(ei >= 0 ? (e.mutual_info[ei] ?? null) : null, 3)} nats`,
        title: "mutual information: how much the model itself is unsure, in nats",
      }),
      el("span", {
        text: `data unc. σ² ${fmt(ei >= 0 ? (e.data_uncertainty[ei] ?? null) : null, 2)}`,
        title: "data uncertainty: noise in the image itself, a variance σ² (no unit)",
      }),
      el("span", {
        testid: "rec-wrist",
        text: `wrist ${fmt(wi >= 0 ? (tl.wrist.commanded[wi] ?? null) : null, 1)}° → ${fmt(wi >= 0 ? (tl.wrist.actual[wi] ?? null) : null, 1)}°`,
      }),
      el("span", { testid: "rec-autonomy", text: `autonomy ${a?.state ?? "–"}${a?.reason ? ` (${a.reason})` : ""}` }),
      el("span", { testid: "rec-key", text: `last key: ${k === undefined ? "–" : keyWords(k.type, k.key)}` }),
    );
    this.plot?.redraw(false, false);
  }
}
