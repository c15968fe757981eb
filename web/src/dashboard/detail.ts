// A finished (or running) session's recorded traces: calibrated probability and the
// three uncertainty measures over session time, with the split marks as vertical lines.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import type { Event as SessionEvent } from "../generated/protocol";

export interface TraceData {
  t: number[];
  p: (number | null)[];
  entropy: (number | null)[];
  mi: (number | null)[];
  du: (number | null)[];
  marks: number[];
}

function num(d: Record<string, unknown>, ...keys: string[]): number | null {
  for (const k of keys) {
    const v = d[k];
    if (typeof v === "number" && Number.isFinite(v)) return v;
  }
  return null;
}

/** Pull the estimate samples and the live mark times out of a session's events. */
export function traceData(events: readonly SessionEvent[]): TraceData {
  const out: TraceData = { t: [], p: [], entropy: [], mi: [], du: [], marks: [] };
  // An undo event cancels the mark it names (the mark stays in the record).
  const undone = new Set(events.filter((e) => e.kind === "undo").map((e) => e.data["undoes"]));
  for (const e of [...events].sort((a, b) => a.seq - b.seq)) {
    if (e.kind === "mark" && !undone.has(e.seq)) out.marks.push(e.t);
    if (e.kind !== "estimate") continue;
    out.t.push(e.t);
    out.p.push(num(e.data, "p_calibrated", "p"));
    out.entropy.push(num(e.data, "entropy"));
    out.mi.push(num(e.data, "mi", "mutual_info"));
    out.du.push(num(e.data, "du", "data_uncertainty"));
  }
  return out;
}

export class DetailTrace {
  private plot: uPlot | null = null;

  constructor(private readonly host: HTMLElement) {}

  show(d: TraceData): void {
    this.plot?.destroy();
    this.plot = null;
    this.host.dataset["samples"] = String(d.t.length);
    this.host.dataset["marks"] = String(d.marks.length);
    if (d.t.length === 0) return;
    const marks = d.marks;
    const muted = getComputedStyle(document.documentElement).getPropertyValue("--muted").trim() || "#8a94a6";
    const grid = { stroke: "rgba(128,128,128,0.18)", width: 1 };
    this.plot = new uPlot(
      {
        width: Math.max(300, this.host.clientWidth),
        height: 240,
        legend: { show: true, live: false },
        scales: { x: { time: false }, y: { range: [0, 1.05] }, u: { range: (_u, _a, max) => [0, Math.max(0.5, max * 1.1)] } },
        axes: [
          { stroke: muted, grid, ticks: grid, values: (_u, s) => s.map((v) => `${Number(v.toFixed(2))} s`) },
          { stroke: muted, grid, ticks: grid, scale: "y", label: "p̂", size: 44 },
          { stroke: muted, scale: "u", side: 1, grid: { show: false }, label: "nats", size: 44 },
        ],
        series: [
          {},
          { label: "p̂ calibrated", stroke: "#10b981", width: 2, scale: "y", points: { show: false } },
          { label: "entropy", stroke: "#3b82f6", width: 1.5, scale: "u", points: { show: false } },
          { label: "mutual info", stroke: "#f59e0b", width: 1.5, scale: "u", points: { show: false } },
          { label: "data unc.", stroke: "#a855f7", width: 1.5, scale: "u", points: { show: false } },
        ],
        hooks: {
          draw: [
            (u) => {
              const ctx = u.ctx;
              ctx.save();
              ctx.strokeStyle = "#ef4444";
              ctx.setLineDash([4, 4]);
              ctx.lineWidth = 1;
              for (const m of marks) {
                const x = u.valToPos(m, "x", true);
                ctx.beginPath();
                ctx.moveTo(x, u.bbox.top);
                ctx.lineTo(x, u.bbox.top + u.bbox.height);
                ctx.stroke();
              }
              ctx.restore();
            },
          ],
        },
      },
      [d.t, d.p, d.entropy, d.mi, d.du],
      this.host,
    );
  }
}
