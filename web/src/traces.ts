// Live scrolling traces: the three uncertainty measures, and the calibrated
// probability against the threshold θ. Null values (no estimate yet) leave gaps. Samples arrive at the telemetry rate; the
// charts redraw at most once per animation frame.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

export interface TraceSample {
  t: number;
  entropy: number | null;
  mutualInfo: number | null;
  dataUncertainty: number | null;
  pCalibrated: number | null;
  theta: number;
}

const COLORS = {
  entropy: "#3b82f6",
  mutualInfo: "#f59e0b",
  dataUncertainty: "#a855f7",
  pCalibrated: "#10b981",
  theta: "#ef4444",
};

/** Unit of the uncertainty chart's axis (drawn by uPlot on the canvas; also the chart's data-unit). */
export const UNCERTAINTY_UNIT = "nats";

function css(name: string, fallback: string): string {
  const v = getComputedStyle(document.documentElement).getPropertyValue(name).trim();
  return v === "" ? fallback : v;
}

export class Traces {
  private readonly t: number[] = [];
  private readonly h: (number | null)[] = [];
  private readonly mi: (number | null)[] = [];
  private readonly du: (number | null)[] = [];
  private readonly p: (number | null)[] = [];
  private readonly th: number[] = [];
  private readonly unc: uPlot;
  private readonly prob: uPlot;
  private dirty = false;
  private samples = 0;

  constructor(
    private readonly uncEl: HTMLElement,
    private readonly probEl: HTMLElement,
    private readonly windowS = 20,
  ) {
    const axisColor = css("--muted", "#8a94a6");
    const grid = { stroke: css("--grid", "rgba(128,128,128,0.18)"), width: 1 };
    const xAxis: uPlot.Axis = {
      stroke: axisColor,
      grid,
      ticks: grid,
      values: (_u, splits) => {
        const last = this.t.length > 0 ? this.t[this.t.length - 1]! : 0;
        return splits.map((v) => `${Math.round(v - last)} s`);
      },
    };
    const xScale: uPlot.Scale = {
      time: false,
      range: () => {
        const last = this.t.length > 0 ? this.t[this.t.length - 1]! : this.windowS;
        return [last - this.windowS, last];
      },
    };
    const base = (el: HTMLElement): Pick<uPlot.Options, "width" | "height" | "cursor" | "legend"> => ({
      width: Math.max(200, el.clientWidth),
      height: Math.max(120, el.clientHeight - 30),
      cursor: { show: false },
      legend: { show: true, live: false },
    });
    this.unc = new uPlot(
      {
        ...base(uncEl),
        scales: { x: xScale, y: { range: (_u, _min, max) => [0, Math.max(0.5, max * 1.1)] } },
        // Entropy and mutual information are in nats; data uncertainty (a variance, no
        // unit) shares the axis.
        axes: [xAxis, { stroke: axisColor, grid, ticks: grid, size: 50, label: UNCERTAINTY_UNIT, labelSize: 16 }],
        series: [
          {},
          { label: "Entropy", stroke: COLORS.entropy, width: 2, points: { show: false } },
          { label: "Mutual information", stroke: COLORS.mutualInfo, width: 2, points: { show: false } },
          { label: "Data uncertainty", stroke: COLORS.dataUncertainty, width: 2, points: { show: false } },
        ],
      },
      [this.t, this.h, this.mi, this.du],
      uncEl,
    );
    this.prob = new uPlot(
      {
        ...base(probEl),
        scales: { x: xScale, y: { range: [0, 1] } },
        axes: [
          xAxis,
          { stroke: axisColor, grid, ticks: grid, size: 50, label: "p̂", labelSize: 16, values: (_u, s) => s.map((v) => v.toFixed(1)) },
        ],
        series: [
          {},
          {
            label: "Calibrated probability",
            stroke: COLORS.pCalibrated,
            width: 2.5,
            fill: "rgba(16,185,129,0.12)",
            points: { show: false },
          },
          { label: "θ (effective)", stroke: COLORS.theta, width: 2, dash: [8, 5], points: { show: false }, paths: uPlot.paths.stepped?.({ align: 1 }) },
        ],
      },
      [this.t, this.p, this.th],
      probEl,
    );
    uncEl.dataset["unit"] = UNCERTAINTY_UNIT;
    const ro = new ResizeObserver(() => this.resize());
    ro.observe(uncEl);
    ro.observe(probEl);
  }

  /** How many samples have been received (for the UI's own status readouts). */
  get count(): number {
    return this.samples;
  }

  push(s: TraceSample): void {
    const last = this.t.length > 0 ? this.t[this.t.length - 1]! : -Infinity;
    if (s.t < last) this.clear(); // the backend restarted: its clock started again
    this.t.push(s.t);
    this.h.push(s.entropy);
    this.mi.push(s.mutualInfo);
    this.du.push(s.dataUncertainty);
    this.p.push(s.pCalibrated);
    this.th.push(s.theta);
    let drop = 0;
    while (drop < this.t.length && this.t[drop]! < s.t - this.windowS - 1) drop++;
    if (drop > 0) for (const a of [this.t, this.h, this.mi, this.du, this.p, this.th]) a.splice(0, drop);
    this.samples++;
    this.uncEl.dataset["samples"] = String(this.samples);
    this.probEl.dataset["samples"] = String(this.samples);
    if (!this.dirty) {
      this.dirty = true;
      requestAnimationFrame(() => this.redraw());
    }
  }

  private clear(): void {
    for (const a of [this.t, this.h, this.mi, this.du, this.p, this.th]) a.length = 0;
  }

  private redraw(): void {
    this.dirty = false;
    this.unc.setData([this.t, this.h, this.mi, this.du]);
    this.prob.setData([this.t, this.p, this.th]);
  }

  private resize(): void {
    for (const [u, el] of [
      [this.unc, this.uncEl],
      [this.prob, this.probEl],
    ] as const) {
      const legend = el.querySelector(".u-legend")?.clientHeight ?? 28;
      u.setSize({ width: Math.max(200, el.clientWidth), height: Math.max(100, el.clientHeight - legend - 4) });
    }
  }
}
