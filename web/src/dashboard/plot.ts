// Table III as grouped SVG bars: mean session time per participant, shared beside
// manual, with ±1 SD whiskers. Plain SVG so it scales and prints without a chart lib.

import type { Mode } from "../generated/protocol";

export interface BarGroup {
  label: string;
  values: Record<Mode, { mean: number | null; sd: number | null }>;
}

const NS = "http://www.w3.org/2000/svg";
const COLORS: Record<Mode, string> = { shared: "#10b981", manual: "#3b82f6" };

function svg<K extends keyof SVGElementTagNameMap>(tag: K, attrs: Record<string, string | number>): SVGElementTagNameMap[K] {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
  return e;
}

/** A "nice" axis maximum at or above ``v`` (1, 2 or 5 times a power of ten). */
export function niceMax(v: number): number {
  if (!(v > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(v));
  for (const m of [1, 2, 5, 10]) if (m * p >= v) return m * p;
  return 10 * p;
}

export function renderBars(host: HTMLElement, groups: readonly BarGroup[]): void {
  host.replaceChildren();
  const modes: Mode[] = ["shared", "manual"];
  if (!groups.some((g) => modes.some((m) => g.values[m].mean !== null))) {
    const p = document.createElement("p");
    p.className = "placeholder";
    p.dataset["testid"] = "results-plot-empty";
    p.textContent = "No results yet: a mean needs at least three completed sessions in a mode.";
    host.append(p);
    return;
  }
  const top = Math.max(
    ...groups.flatMap((g) => modes.map((m) => (g.values[m].mean ?? 0) + (g.values[m].sd ?? 0))),
  );
  const ymax = niceMax(top);
  const W = Math.max(320, 70 + groups.length * 90);
  const H = 220;
  const left = 44;
  const bottom = 30;
  const plotH = H - bottom - 12;
  const y = (v: number): number => 12 + plotH * (1 - v / ymax);
  const root = svg("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, role: "img" });
  root.setAttribute("aria-label", "mean session time per participant and mode");
  // 1 and 5 (× 10^k) split into five steps, 2 into four: every tick a round number.
  const mantissa = Math.round(ymax / 10 ** Math.floor(Math.log10(ymax)));
  const ticks = mantissa === 2 ? 4 : 5;
  const step = ymax / ticks;
  for (let i = 0; i <= ticks; i++) {
    const v = step * i;
    root.append(svg("line", { x1: left, x2: W - 6, y1: y(v), y2: y(v), class: "plot-grid" }));
    const t = svg("text", { x: left - 6, y: y(v) + 4, "text-anchor": "end", class: "plot-label" });
    t.textContent = v.toFixed(step < 1 ? 1 : 0);
    root.append(t);
  }
  const yl = svg("text", { x: 10, y: 10, class: "plot-label" });
  yl.textContent = "s";
  root.append(yl);
  const slot = (W - left - 6) / groups.length;
  const bw = Math.min(28, slot / 3);
  groups.forEach((g, gi) => {
    const cx = left + slot * (gi + 0.5);
    modes.forEach((m, mi) => {
      const { mean, sd } = g.values[m];
      if (mean === null) return;
      const x = cx + (mi === 0 ? -bw - 2 : 2);
      const r = svg("rect", { x, y: y(mean), width: bw, height: Math.max(0, y(0) - y(mean)), fill: COLORS[m] });
      r.dataset["testid"] = `bar-${gi}-${m}`;
      r.dataset["value"] = mean.toFixed(3);
      const tip = svg("title", {});
      tip.textContent = `${g.label} ${m}: ${mean.toFixed(2)} s${sd === null ? "" : ` (SD ${sd.toFixed(2)})`}`;
      r.append(tip);
      root.append(r);
      if (sd !== null && sd > 0) {
        const xm = x + bw / 2;
        root.append(svg("line", { x1: xm, x2: xm, y1: y(mean + sd), y2: y(Math.max(0, mean - sd)), class: "plot-whisker" }));
        root.append(svg("line", { x1: xm - 5, x2: xm + 5, y1: y(mean + sd), y2: y(mean + sd), class: "plot-whisker" }));
      }
    });
    const t = svg("text", { x: cx, y: H - 10, "text-anchor": "middle", class: "plot-label" });
    t.textContent = g.label;
    root.append(t);
  });
  const legend = document.createElement("div");
  legend.className = "plot-legend";
  for (const m of modes) {
    const s = document.createElement("span");
    const sw = document.createElement("i");
    sw.style.background = COLORS[m];
    s.append(sw, `${m} control`);
    legend.append(s);
  }
  host.append(root, legend);
}
