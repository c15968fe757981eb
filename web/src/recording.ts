// The console's record toggle: free runs to an MCAP file (docs/recording.md). Study
// sessions are always recorded; the state comes from GET /api/recording, changes are
// PUT there (operators, clinicians, admins; observers see the state only).

import { get, request } from "./common/http";
import { byTestId, setLine, setText } from "./dom";
import type { RecordingState } from "./generated/protocol";

export class RecordToggle {
  private readonly button = byTestId<HTMLButtonElement>("record-toggle");
  private readonly status = byTestId("record-status");
  private state: RecordingState | null = null;

  private readonly mayChange: boolean;

  constructor(mayChange: boolean) {
    this.mayChange = mayChange;
    this.button.disabled = !mayChange;
    this.button.addEventListener("click", () => {
      this.button.blur(); // keys back to the arm
      void this.set(!(this.state?.free_run ?? false));
    });
  }

  async refresh(): Promise<void> {
    try {
      this.show(await get<RecordingState>("/api/recording", { redirectOn401: false }));
    } catch (e) {
      this.button.disabled = true;
      setLine(this.status, e instanceof Error ? e.message : String(e));
    }
  }

  private async set(on: boolean): Promise<void> {
    try {
      this.show(await request<RecordingState>("PUT", "/api/recording", { free_run: on }));
    } catch (e) {
      setLine(this.status, `not changed: ${e instanceof Error ? e.message : String(e)}`);
      this.status.classList.add("error");
    }
  }

  private show(s: RecordingState): void {
    this.state = s;
    this.status.classList.remove("error");
    if (!s.available) {
      this.button.disabled = true;
      setLine(this.status, "this server does not record");
      return;
    }
    this.button.disabled = !this.mayChange;
    this.button.dataset["on"] = String(s.free_run);
    this.button.setAttribute("aria-pressed", String(s.free_run));
    setText(this.button, s.free_run ? "Recording runs ●" : "Record runs");
    this.status.dataset["recording"] = String(s.recording);
    const error = s.error ?? null;
    if (!s.recording && error !== null) {
      // a file that could not be made or failed (a full disk): say so, do not look idle
      this.status.classList.add("error");
      setLine(this.status, `NOT RECORDING: ${error}`);
      return;
    }
    setLine(
      this.status,
      s.recording
        ? `${s.session_id !== null ? `session ${s.session_id}` : "free run"} → ${s.file ?? ""}${s.dropped > 0 ? ` (${s.dropped} dropped)` : ""}`
        : "not recording",
    );
  }
}
