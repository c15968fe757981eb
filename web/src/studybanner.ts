// The console's notice of a study session: while one runs, which participant and which
// control mode it set the console to; after it ends, that the console stays in that
// mode until someone changes it. Follows GET /api/sessions/current (needs a server
// with study storage; without one the banner stays hidden).

import { byTestId, setData, setText } from "./dom";
import { HttpError, get } from "./common/http";
import type { Mode, SessionDetail as CurrentSession } from "./generated/protocol";

export class StudyBanner {
  private readonly el = byTestId("study-banner");
  private readonly text = byTestId("study-banner-text");
  private readonly ok = byTestId<HTMLButtonElement>("study-banner-dismiss");
  private running: CurrentSession | null = null;
  private ended: CurrentSession | null = null;
  private consoleMode: Mode | null = null;
  private available = true;
  private inFlight = false;

  /** ``onRunning`` hears the running session (or null) after each poll. */
  constructor(private readonly onRunning: (s: CurrentSession | null) => void = () => {}) {
    this.ok.addEventListener("click", () => {
      this.ended = null;
      this.render();
    });
  }

  /** The mode the console runs in now (telemetry). */
  mode(m: Mode): void {
    if (m === this.consoleMode) return;
    this.consoleMode = m;
    // The operator changed the mode after the session: the notice has done its job.
    if (this.ended !== null && m !== this.ended.mode) this.ended = null;
    this.render();
  }

  poll(): void {
    if (!this.available || this.inFlight) return;
    this.inFlight = true;
    get<CurrentSession | null>("/api/sessions/current", { redirectOn401: false })
      .then((s) => {
        if (s === null && this.running !== null) this.ended = this.running;
        if (s !== null) this.ended = null;
        this.running = s;
        this.render();
        this.onRunning(s);
      })
      .catch((e: unknown) => {
        // 503: no study storage on this server; 401/403: not for this user.
        if (e instanceof HttpError && [401, 403, 404, 503].includes(e.status)) this.available = false;
      })
      .finally(() => {
        this.inFlight = false;
      });
  }

  private render(): void {
    const r = this.running;
    const e = this.ended;
    this.ok.hidden = r !== null || e === null;
    if (r !== null) {
      let msg = `Study session running: ${r.participant_code} · #${r.ordinal + 1} · ${r.mode} control. The session set the console to ${r.mode} mode; mode, θ and model stay locked until it stops.`;
      if (this.consoleMode !== null && this.consoleMode !== r.mode) {
        msg += ` The console is now in ${this.consoleMode} mode: this session's times no longer follow its protocol.`;
      }
      setData(this.el, "state", "running");
      setData(this.el, "mode", r.mode);
      setText(this.text, msg);
      this.el.hidden = false;
    } else if (e !== null) {
      setData(this.el, "state", "ended");
      setData(this.el, "mode", e.mode);
      setText(
        this.text,
        `Study session ${e.participant_code} · #${e.ordinal + 1} ended. The console stays in ${e.mode} mode (set by the session) until you change it.`,
      );
      this.el.hidden = false;
    } else {
      this.el.hidden = true;
      setData(this.el, "state", "none");
    }
  }
}
