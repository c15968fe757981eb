// Shared-control settings: mode, threshold θ (slider + number, step 0.002 as in the
// paper's sweep), override hold time, model and the run folder it comes from (GET
// /api/settings/runs, PUT /api/settings/run). Changes are PUT to /api/settings;
// the values the loop actually uses come back in telemetry and are shown unless the
// operator is editing that control right now.

import { getRuns, getSettings, putRun, putSettings } from "./api";
import { byTestId, setLine } from "./dom";
import type { StatusLine } from "./status";
import { LIMITS, MODEL_NAMES } from "./wire";
import type { Mode, ModelName, Settings, SettingsUpdate } from "./wire";

const THETA_STEP = 0.002;
const THETA = LIMITS.threshold;
const SUSPEND = LIMITS.suspend_s;

/** θ on the slider's grid; only for values already checked to lie in its range. */
export function roundTheta(v: number): number {
  const clamped = Math.max(THETA.min, Math.min(THETA.max, v));
  return Math.round(clamped / THETA_STEP) * THETA_STEP;
}

export class SettingsPanel {
  private readonly slider = byTestId<HTMLInputElement>("theta-slider");
  private readonly number = byTestId<HTMLInputElement>("theta-input");
  private readonly suspend = byTestId<HTMLInputElement>("suspend-input");
  private readonly model = byTestId<HTMLSelectElement>("model-select");
  private readonly run = document.createElement("select");
  private readonly modeButtons = [byTestId("mode-shared"), byTestId("mode-manual")];
  private readonly effective = byTestId("effective-theta");
  private readonly lockNote = byTestId("settings-lock");
  private locked: string | null = null;
  private thetaTimer: number | null = null;
  private inFlight = 0;
  private mode: Mode = "shared";

  constructor(private readonly status: StatusLine) {
    for (const input of [this.slider, this.number]) {
      input.min = String(THETA.min);
      input.max = String(THETA.max);
    }
    this.suspend.min = String(SUSPEND.min);
    this.suspend.max = String(SUSPEND.max);
    this.model.replaceChildren(...MODEL_NAMES.map((m: ModelName) => new Option(m.toUpperCase(), m)));
    // The run folders the console offers, in the model's row (a folder of grasp adapt).
    this.run.dataset["testid"] = "run-select";
    this.run.setAttribute("aria-label", "run folder");
    this.run.title = "the run folder the model comes from (runs_dir, grasp adapt); shipped: the model's own";
    this.run.style.maxWidth = "10em";
    this.run.replaceChildren(new Option("shipped", ""));
    const cell = document.createElement("span");
    cell.style.display = "flex";
    cell.style.gap = "0.3em";
    this.model.replaceWith(cell);
    cell.append(this.model, this.run);
    this.run.addEventListener("change", () => {
      this.switchRun(this.run.value === "" ? null : this.run.value);
      this.run.blur();
    });
    this.loadRuns();
    this.slider.addEventListener("input", () => {
      const v = roundTheta(Number(this.slider.value));
      this.number.value = v.toFixed(3);
      this.scheduleTheta(v);
    });
    this.slider.addEventListener("change", () => this.slider.blur()); // keys back to the arm
    this.number.addEventListener("change", () => {
      const raw = Number(this.number.value);
      if (!Number.isFinite(raw) || this.number.value.trim() === "") {
        this.setStatus(`θ must be a number between ${THETA.min} and ${THETA.max}; not saved`, true);
        return;
      }
      if (raw < THETA.min || raw > THETA.max) {
        // Refused, never clamped: 1.5 is not "autonomy off" and −0.3 is not "act always".
        const got = this.number.value.trim();
        this.setStatus(`θ must be between ${THETA.min} and ${THETA.max}, got ${got}; not saved`, true);
        return;
      }
      const v = roundTheta(raw);
      this.number.value = v.toFixed(3);
      this.slider.value = String(v);
      this.send({ threshold: v });
    });
    this.number.addEventListener("keydown", (ev) => {
      if (ev.key === "Enter" || ev.key === "Escape") this.number.blur();
    });
    this.suspend.addEventListener("change", () => {
      const v = Number(this.suspend.value);
      if (this.suspend.value.trim() === "" || !Number.isFinite(v) || v < SUSPEND.min || v > SUSPEND.max) {
        this.setStatus(`override hold must be between ${SUSPEND.min} and ${SUSPEND.max} s`, true);
        return;
      }
      this.send({ suspend_s: v });
      this.suspend.blur();
    });
    this.model.addEventListener("change", () => {
      const m = MODEL_NAMES.find((n) => n === this.model.value);
      if (m !== undefined) this.send({ model: m });
      this.model.blur();
    });
    for (const b of this.modeButtons) {
      b.addEventListener("click", () => {
        const m = b.dataset["mode"] === "manual" ? "manual" : "shared";
        this.showMode(m);
        this.send({ mode: m });
        b.blur();
      });
    }
  }

  /** While a study session runs its mode, θ, model and override hold are its protocol:
   *  the server refuses changes (docs/study.md), so the controls are disabled with the
   *  reason. ``null`` unlocks them (observers' controls stay disabled). */
  lock(reason: string | null): void {
    if (reason === this.locked) return;
    this.locked = reason;
    const readOnly = document.body.classList.contains("observer");
    const controls = [...this.modeButtons, this.slider, this.number, this.suspend, this.model, this.run] as (
      | HTMLButtonElement
      | HTMLInputElement
      | HTMLSelectElement
    )[];
    for (const c of controls) {
      c.disabled = readOnly || reason !== null;
      if (reason !== null) c.title = reason;
      else c.removeAttribute("title");
    }
    this.lockNote.hidden = reason === null;
    this.lockNote.title = reason ?? "";
  }

  /** Values from GET/PUT /api/settings (and the telemetry hello). */
  apply(s: Settings): void {
    this.model.value = s.model;
    if (document.activeElement !== this.suspend) this.suspend.value = String(s.suspend_s);
    this.showTheta(s.threshold);
    this.showMode(s.mode);
  }

  /** Whether the operator is changing something right now (a request in flight or
   *  pending); server values must not overwrite the controls meanwhile. */
  get busy(): boolean {
    return this.inFlight > 0 || this.thetaTimer !== null;
  }

  /** Values the loop reports in telemetry. */
  reflect(theta: number, mode: Mode): void {
    if (!this.busy) {
      // In manual mode the loop may report the effective θ (1); keep the operator's value.
      if (mode === "shared") this.showTheta(theta);
      this.showMode(mode);
    }
  }

  private showTheta(theta: number): void {
    const editing = document.activeElement === this.number || document.activeElement === this.slider;
    if (editing) return;
    const text = theta.toFixed(3);
    if (this.number.value !== text) this.number.value = text;
    if (Number(this.slider.value) !== theta) this.slider.value = String(theta);
    this.showEffective();
  }

  /** The θ the loop uses: the operator's in shared mode, 1 (autonomy off) in manual. */
  private showEffective(): void {
    const manual = this.mode === "manual";
    setLine(
      this.effective,
      manual
        ? "manual mode: effective θ = 1, autonomy off"
        : `shared mode: autonomy acts when p̂ ≥ θ = ${Number(this.number.value).toFixed(3)}`,
    );
    this.effective.dataset["off"] = String(manual);
    this.slider.classList.toggle("inactive", manual);
    this.number.classList.toggle("inactive", manual);
  }

  private showMode(mode: Mode): void {
    this.mode = mode;
    for (const b of this.modeButtons) {
      const on = b.dataset["mode"] === this.mode;
      b.setAttribute("aria-checked", String(on));
      b.classList.toggle("on", on);
    }
    this.showEffective();
  }

  private scheduleTheta(v: number): void {
    if (this.thetaTimer !== null) window.clearTimeout(this.thetaTimer);
    this.thetaTimer = window.setTimeout(() => {
      this.thetaTimer = null;
      this.send({ threshold: v });
    }, 120);
  }

  /** The run folders and the one in use, into the run picker. */
  private loadRuns(): void {
    getRuns()
      .then((r) => {
        const options = r.runs.map((x) => {
          const acc = x.eval_accuracy === null ? "" : `, accuracy ${(100 * x.eval_accuracy).toFixed(1)} %`;
          return new Option(`${x.name} (${x.kind}${acc})`, x.name);
        });
        this.run.replaceChildren(new Option("shipped", ""), ...options);
        this.run.value = r.active ?? "";
      })
      .catch(() => {
        this.run.title = "the console lists no run folders";
      });
  }

  private switchRun(name: string | null): void {
    this.inFlight++;
    this.setStatus("saving…", false);
    putRun(name)
      .then((s) => {
        this.inFlight--;
        this.apply(s);
        this.setStatus(name === null ? "running the shipped model" : `running ${name}`, false);
        this.loadRuns();
      })
      .catch((e: unknown) => {
        this.inFlight--;
        this.setStatus(`not switched: ${e instanceof Error ? e.message : String(e)}`, true);
        this.loadRuns(); // show the run in force again
      });
  }

  private send(patch: SettingsUpdate): void {
    this.inFlight++;
    this.setStatus("saving…", false);
    putSettings(patch)
      .then((s) => {
        this.inFlight--;
        this.apply(s);
        this.setStatus("saved", false);
        if (patch.model !== undefined) this.loadRuns(); // a model switch leaves the run
      })
      .catch((e: unknown) => {
        this.inFlight--;
        this.setStatus(`not saved: ${e instanceof Error ? e.message : String(e)}`, true);
        // show what is in force again (a refused mode click must not look applied)
        getSettings()
          .then((s) => {
            if (!this.busy) this.apply(s);
          })
          .catch(() => {});
      });
  }

  private setStatus(text: string, error: boolean): void {
    // "saving…" stays until the answer replaces it; the answer expires
    this.status.show(text, text === "saving…" ? { ttlMs: 0 } : { error });
  }
}
