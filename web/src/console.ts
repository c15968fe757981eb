// Renders one telemetry message onto the operator page.

import { byTestId, fmt, setData, setLine, setText } from "./dom";
import type { WristGauge } from "./gauge";
import { effectiveTheta, nameClasses } from "./wire";
import type { AutonomyStateName, TelemetryView } from "./wire";

const AUTONOMY_TEXT: Record<AutonomyStateName, string> = {
  active: "Active",
  holding: "Holding",
  suspended: "Suspended",
  blocked: "Blocked",
};

/** What autonomy is doing, in words an operator reads at a glance (no server clock,
 *  no class indices). */
export function autonomyDetail(m: TelemetryView, names: readonly string[]): string {
  if (m.estop) return "emergency stop: nothing moves until re-armed";
  if (m.mode === "manual") return "manual mode: autonomy never moves the wrist (θ = 1)";
  const target = m.targetName ?? "target";
  switch (m.autonomy) {
    case "suspended":
      if (m.suspendedUntil === null) return "paused while you turn the wrist";
      return `paused by your wrist command · ${Math.max(0, m.suspendedUntil - m.t).toFixed(1)} s left`;
    case "active":
      return `turning the wrist to ${m.wristCommandedDeg.toFixed(0)}° for the ${target}`;
    case "holding":
      if (m.pCalibrated !== null && m.pCalibrated < m.theta) {
        return `p̂ ${fmt(m.pCalibrated)} below θ ${fmt(m.theta)}: the wrist stays where it is`;
      }
      return nameClasses(m.autonomyReason ?? "", names);
    case "blocked":
      return nameClasses(m.autonomyReason ?? "", names);
  }
}

export class ConsoleView {
  private readonly target = byTestId("predicted-target");
  private readonly prob = byTestId("predicted-prob");
  private readonly probLabel = byTestId("predicted-prob-label");
  private readonly thetaNote = byTestId("value-theta-note");
  private readonly bars = byTestId("class-bars");
  private readonly overlay = byTestId("camera-overlay");
  private readonly entropy = byTestId("value-entropy");
  private readonly mi = byTestId("value-mi");
  private readonly du = byTestId("value-data-uncertainty");
  private readonly pcal = byTestId("value-p-calibrated");
  private readonly theta = byTestId("value-theta");
  private readonly autonomy = byTestId("autonomy-state");
  private readonly autonomyDetail = byTestId("autonomy-detail");
  private readonly gripper = byTestId("gripper-state");
  private readonly wristCmd = byTestId("wrist-commanded");
  private readonly wristAct = byTestId("wrist-actual");
  private readonly loopRate = byTestId("loop-rate");
  private readonly latInfer = byTestId("latency-infer");
  private readonly latTotal = byTestId("latency-total");
  private readonly recvRate = byTestId("recv-rate");
  private readonly frameAge = byTestId("frame-age");
  private readonly faults = byTestId("faults");
  private readonly age = byTestId("telemetry-age");
  private readonly overruns = byTestId("overruns");
  private readonly overrunsRecent = byTestId("overruns-recent");
  private readonly overrunWindow = new RecentCount(10_000);
  private readonly activity = byTestId("activity");
  private readonly meta = byTestId("prediction-meta");
  private barRows: { row: HTMLElement; fill: HTMLElement; value: HTMLElement }[] = [];

  constructor(private readonly gauge: WristGauge) {}

  render(m: TelemetryView, clientHz: number | null, ageMs: number | null, loopHz: number | null): void {
    const names = m.classNames.length === m.probs.length ? m.classNames : m.probs.map((_, i) => `#${i + 1}`);
    this.renderBars(names, m);
    const p = m.pCalibrated;
    const theta = effectiveTheta(m.theta, m.mode);
    const autonomyOff = m.mode === "manual" || m.estop;
    // Green only where autonomy may act on it.
    const confident = p !== null && p >= theta && !autonomyOff;
    const name = m.targetName ?? "–";
    setText(this.target, name);
    setText(this.prob, p === null ? "–" : `${(p * 100).toFixed(0)}%`);
    setData(this.prob, "confident", String(confident));
    setText(this.probLabel, autonomyOff ? "calibrated p̂ · autonomy off" : "calibrated p̂");
    setText(this.overlay, m.targetName === null || p === null ? "" : `${m.targetName} · p̂ ${fmt(p, 2)}`);
    setData(this.overlay, "confident", String(confident));

    setText(this.entropy, fmt(m.entropy));
    setText(this.mi, fmt(m.mutualInfo));
    setText(this.du, fmt(m.dataUncertainty));
    setText(this.pcal, fmt(p));
    setText(this.theta, fmt(theta));
    setData(this.theta, "effective", theta.toFixed(3));
    setText(this.thetaNote, m.mode === "manual" ? "manual mode: autonomy off" : "");

    setData(this.autonomy, "state", m.autonomy);
    setData(this.autonomy, "off", String(autonomyOff));
    setText(this.autonomy, m.estop ? "Stopped" : m.mode === "manual" ? "Off" : AUTONOMY_TEXT[m.autonomy]);
    setLine(this.autonomyDetail, autonomyDetail(m, names));

    setData(this.gripper, "state", m.gripperClosed ? "closed" : "open");
    const moving = m.gripperClosed !== m.gripperCommandedClosed;
    setText(this.gripper, `${m.gripperClosed ? "Closed" : "Open"}${moving ? "…" : ""}`);
    setData(this.gripper, "commanded", m.gripperCommandedClosed ? "closed" : "open");

    this.gauge.set(m.wristCommandedDeg, m.wristActualDeg);
    setText(this.wristCmd, `${m.wristCommandedDeg.toFixed(1)}°`);
    setData(this.wristCmd, "deg", m.wristCommandedDeg.toFixed(2));
    setText(this.wristAct, `${m.wristActualDeg.toFixed(1)}°`);
    setData(this.wristAct, "deg", m.wristActualDeg.toFixed(2));

    setText(this.loopRate, loopHz === null ? "–" : loopHz.toFixed(1));
    setText(this.recvRate, clientHz === null ? "–" : clientHz.toFixed(0));
    const ms = (v: number | undefined): string => (v === undefined ? "–" : v.toFixed(1));
    setText(this.latInfer, ms(m.latencyMs["loop.infer"] ?? m.latencyMs["infer"]));
    setText(this.latTotal, ms(m.latencyMs["loop.total"] ?? m.latencyMs["total"]));
    this.latTotal.title = Object.entries(m.latencyMs)
      .map(([k, v]) => `${k}: ${v.toFixed(2)} ms`)
      .join("\n");
    const frameAge = m.frameAgeS === null ? null : m.frameAgeS * 1000;
    setText(this.frameAge, frameAge === null ? "–" : frameAge.toFixed(0));
    setText(this.age, ageMs === null ? "–" : ageMs.toFixed(0));
    // The total only grows; what matters is whether steps overrun now.
    const recent = this.overrunWindow.add(performance.now(), m.overruns);
    setText(this.overruns, String(m.overruns));
    setText(this.overrunsRecent, `${recent} in 10 s`);
    setData(this.overruns, "nonzero", String(recent > 0));
    setData(this.overrunsRecent, "nonzero", String(recent > 0));
    setText(this.faults, m.faults.join(", "));
    setText(this.activity, m.activity === null ? "" : `simulated user: ${m.activity}`);
    const parts = [m.model === null ? "no estimate yet" : `model ${m.model.toUpperCase()}`];
    if (m.frameId !== null) parts.push(`frame ${m.frameId}`);
    setText(this.meta, parts.join(" · "));
  }

  private renderBars(names: string[], m: TelemetryView): void {
    if (this.barRows.length !== names.length) {
      this.barRows = names.map((name, i) => {
        const row = document.createElement("div");
        row.className = "bar";
        row.dataset["testid"] = `class-bar-${i}`;
        const label = document.createElement("span");
        label.className = "bar-label";
        label.textContent = `${i + 1} · ${name}`;
        label.title = `p* of the ${name}: the recognizer's probability before calibration`;
        const track = document.createElement("span");
        track.className = "bar-track";
        const fill = document.createElement("span");
        fill.className = "bar-fill";
        track.append(fill);
        const value = document.createElement("span");
        value.className = "bar-value";
        row.append(label, track, value);
        return { row, fill, value };
      });
      this.bars.replaceChildren(...this.barRows.map((b) => b.row));
    }
    this.barRows.forEach((b, i) => {
      const p = m.probs[i] ?? 0;
      b.fill.style.width = `${(Math.max(0, Math.min(1, p)) * 100).toFixed(1)}%`;
      setText(b.value, p.toFixed(2));
      b.row.classList.toggle("predicted", i === m.target);
      setData(b.row, "p", p.toFixed(3));
    });
  }
}

/** Message rate measured on the client over the last second. */
export class RateMeter {
  private readonly times: number[] = [];

  tick(now: number): void {
    this.times.push(now);
    while (this.times.length > 0 && this.times[0]! < now - 1000) this.times.shift();
  }

  hz(now: number): number | null {
    while (this.times.length > 0 && this.times[0]! < now - 1000) this.times.shift();
    return this.times.length < 2 ? null : this.times.length;
  }
}

/** How much a growing counter rose over the last `windowMs`. */
export class RecentCount {
  private readonly samples: [number, number][] = [];

  constructor(private readonly windowMs: number) {}

  add(now: number, total: number): number {
    this.samples.push([now, total]);
    // Keep one sample at or before the window's start, so the rise covers the window.
    while (this.samples.length > 1 && this.samples[1]![0] <= now - this.windowMs) this.samples.shift();
    const first = this.samples[0]!;
    return Math.max(0, total - first[1]);
  }
}
