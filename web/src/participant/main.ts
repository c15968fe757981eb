// Participant screen: the dual-task start number and the current instruction, large
// and read-only, following the running session (GET /api/sessions/current; with
// ?participant=ID only that participant's).

import "../style.css";
import "../common/pages.css";
import { byTestId, setData, setText } from "../dom";
import { ACTIONS_PER_SESSION, api, instructionText } from "../common/study";
import type { SessionDetail } from "../generated/protocol";

const POLL_MS = 500;

function show(s: SessionDetail | null): void {
  const screen = byTestId("participant-screen");
  const num = byTestId("participant-number");
  const ins = byTestId("participant-instruction");
  const prog = byTestId("participant-progress");
  if (s === null) {
    setData(screen, "status", "waiting");
    setText(num, "–");
    setText(ins, "Waiting for the next session…");
    setText(prog, "");
    return;
  }
  setData(screen, "status", s.status);
  setData(screen, "sessionId", String(s.id));
  setText(num, String(s.start_number));
  setData(ins, "action", String(s.marks));
  setText(ins, s.status === "running" && s.instruction === null ? "Done: wait for the clinician." : instructionText(s));
  setText(prog, `action ${Math.min(s.marks + 1, ACTIONS_PER_SESSION)} of ${ACTIONS_PER_SESSION} · ${s.mode} control`);
}

function main(): void {
  const q = Number(new URLSearchParams(window.location.search).get("participant"));
  const participant = q > 0 ? q : null;
  let inFlight = false;
  const poll = async (): Promise<void> => {
    if (inFlight) return;
    inFlight = true;
    try {
      const s = await api.current();
      show(s !== null && (participant === null || s.participant_id === participant) ? s : null);
      setData(byTestId("participant-screen"), "conn", "ok");
    } catch {
      setData(byTestId("participant-screen"), "conn", "error");
    } finally {
      inFlight = false;
    }
  };
  void poll();
  window.setInterval(() => void poll(), POLL_MS);
}

main();
