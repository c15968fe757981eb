// The study REST API (docs/study.md) as typed calls, and the protocol facts the
// screens show: six grasp-and-place actions per session, instructions, progress.

import type {
  Mode,
  Participant,
  RecordingTimeline,
  ParticipantDetail,
  Results,
  SessionDetail,
  SessionSummary,
} from "../generated/protocol";
import { get, post, request } from "./http";

/** Sessions per participant: 12 per mode, two modes. */
export const SESSIONS_PER_MODE = 12;
/** Grasp-and-place actions per session: three objects to the far row and back. */
export const ACTIONS_PER_SESSION = 6;

/** The instruction text to show for a session (the server decides the order). */
export function instructionText(s: SessionDetail): string {
  if (s.status === "scheduled") return "Not started.";
  if (s.status === "incomplete") return "Session stopped before the sixth action: it does not count (redo it).";
  if (s.status !== "running") return `Session ${s.status}.`;
  return s.instruction?.text ?? "All six actions done: stop the session.";
}

export interface Progress {
  done: number;
  total: number;
  byMode: Record<Mode, number>;
  next: SessionSummary | null;
  running: SessionSummary | null;
  interrupted: SessionSummary[];
  /** Stopped before the sixth mark: not counted until redone. */
  incomplete: SessionSummary[];
}

/** Counts completed sessions and finds the next one to run (lowest scheduled ordinal). */
export function progress(sessions: readonly SessionSummary[]): Progress {
  const live = sessions.filter((s) => s.status !== "redone");
  const done = live.filter((s) => s.status === "completed");
  const byMode: Record<Mode, number> = { shared: 0, manual: 0 };
  for (const s of done) byMode[s.mode] += 1;
  const scheduled = live.filter((s) => s.status === "scheduled").sort((a, b) => a.ordinal - b.ordinal);
  return {
    done: done.length,
    total: 2 * SESSIONS_PER_MODE,
    byMode,
    next: scheduled[0] ?? null,
    running: live.find((s) => s.status === "running") ?? null,
    interrupted: live.filter((s) => s.status === "interrupted"),
    incomplete: live.filter((s) => s.status === "incomplete"),
  };
}

/** Time in s as m:ss.s. */
export function clock(s: number | null): string {
  if (s === null || !Number.isFinite(s)) return "–";
  const m = Math.floor(s / 60);
  const r = s - 60 * m;
  return `${m}:${r.toFixed(1).padStart(4, "0")}`;
}

export const api = {
  participants: (): Promise<Participant[]> => get<Participant[]>("/api/participants"),
  participant: (id: number): Promise<ParticipantDetail> => get<ParticipantDetail>(`/api/participants/${id}`),
  addParticipant: (code: string, notes: string): Promise<ParticipantDetail> =>
    post<ParticipantDetail>("/api/participants", { code, notes }),
  editParticipant: (id: number, patch: { code?: string; notes?: string }): Promise<ParticipantDetail> =>
    request<ParticipantDetail>("PATCH", `/api/participants/${id}`, patch),
  startSession: (participantId: number): Promise<SessionDetail> =>
    post<SessionDetail>("/api/sessions", { participant_id: participantId }),
  session: (id: number): Promise<SessionDetail> => get<SessionDetail>(`/api/sessions/${id}`),
  /** One recording of a session on one time axis (``server/recording/review.py``). */
  timeline: (id: number, n: number): Promise<RecordingTimeline> =>
    get<RecordingTimeline>(`/api/sessions/${id}/recordings/${n}/timeline`),
  /** The running session without its events, or null. */
  current: (): Promise<SessionDetail | null> => get<SessionDetail | null>("/api/sessions/current"),
  mark: (id: number): Promise<SessionDetail> => post<SessionDetail>(`/api/sessions/${id}/mark`),
  stop: (id: number): Promise<SessionDetail> => post<SessionDetail>(`/api/sessions/${id}/stop`),
  undo: (id: number): Promise<SessionDetail> => post<SessionDetail>(`/api/sessions/${id}/undo`),
  setNote: (id: number, seq: number, note: string): Promise<SessionDetail> =>
    request<SessionDetail>("PUT", `/api/sessions/${id}/counting-errors/${seq}/note`, { note }),
  countingError: (id: number, note = ""): Promise<SessionDetail> =>
    post<SessionDetail>(`/api/sessions/${id}/counting-error`, { note }),
  resume: (id: number): Promise<SessionDetail> => post<SessionDetail>(`/api/sessions/${id}/resume`),
  redo: (id: number): Promise<SessionDetail> => post<SessionDetail>(`/api/sessions/${id}/redo`),
  results: (): Promise<Results> => get<Results>("/api/results"),
};

export const RESULTS_CSV = "/api/results.csv";
