// The autonomy log: what the arm did by itself (autonomous wrist rotations), when
// autonomy was blocked, and emergency stops, newest first. Built from the telemetry
// stream on the page, one entry per change (not per tick).

import { fmt, setData } from "./dom";
import type { TelemetryView } from "./wire";

export type LogKind = "autonomous" | "blocked" | "estop" | "rearm" | "released";

const MAX_ENTRIES = 100;

export class ActionLog {
  private prev: TelemetryView | null = null;

  constructor(private readonly list: HTMLElement) {}

  /** Feed every telemetry message (cheap: compares with the previous one). */
  observe(m: TelemetryView): void {
    const p = this.prev;
    this.prev = m;
    if (p === null) {
      // The page just opened: say what autonomy is already doing.
      if (m.estop) this.add("estop", "emergency stop is on");
      else if (m.autonomy === "active") this.add("autonomous", this.turned(m));
      return;
    }
    if (m.estop !== p.estop) {
      this.add(m.estop ? "estop" : "rearm", m.estop ? "emergency stop: all motion off" : "re-armed: keys and autonomy work again");
    }
    if (m.estop) return;
    const turning = m.autonomy === "active";
    const wasTurning = p.autonomy === "active";
    if (turning && (!wasTurning || m.target !== p.target || Math.abs(m.wristCommandedDeg - p.wristCommandedDeg) > 0.5)) {
      this.add("autonomous", this.turned(m));
    } else if (m.autonomy === "blocked" && (p.autonomy !== "blocked" || m.autonomyReason !== p.autonomyReason)) {
      this.add("blocked", `autonomy blocked: ${m.autonomyReason ?? "unknown reason"}`);
    }
  }

  private turned(m: TelemetryView): string {
    return (
      `autonomy turned the wrist to ${m.wristCommandedDeg.toFixed(0)}° for the ${m.targetName ?? "target"} ` +
      `(p̂ ${fmt(m.pCalibrated)} ≥ θ ${fmt(m.theta)})`
    );
  }

  /** An entry from elsewhere (e.g. a key the server released). */
  add(kind: LogKind, text: string): void {
    const li = document.createElement("li");
    li.dataset["kind"] = kind;
    const time = document.createElement("time");
    const now = new Date();
    time.dateTime = now.toISOString();
    time.textContent = now.toLocaleTimeString([], { hour12: false });
    li.append(time, text);
    this.list.prepend(li);
    while (this.list.children.length > MAX_ENTRIES) this.list.lastElementChild?.remove();
    setData(this.list, "count", String(Number(this.list.dataset["count"] ?? 0) + 1));
  }
}

/**
 * Notices when the server let go of an arrow key the page still holds (its heartbeat
 * fail-safe, or a release from elsewhere), from telemetry alone: while an arrow is
 * held on the server, autonomy is `suspended` with no end time. Once the server has
 * shown the key held since the press, a tick without that while the page still holds
 * it means the server released it.
 */
export class ReleaseWatch {
  private confirmed = false;
  private reported = false;

  constructor(private readonly onRelease: () => void) {}

  observe(m: TelemetryView, arrowHeld: boolean): void {
    if (!arrowHeld) {
      this.confirmed = false;
      this.reported = false;
      return;
    }
    if (m.autonomy === "suspended" && m.suspendedUntil === null) {
      this.confirmed = true;
      return;
    }
    if (this.confirmed && !this.reported) {
      this.reported = true;
      this.onRelease();
    }
  }
}
