// The study REST API (docs/study.md) as typed calls, and the protocol facts the
// screens show: six grasp-and-place actions per session, instructions, progress.

import { get, post, request } from "./http";

export type Mode = "shared" | "manual";
export type SessionStatus = "scheduled" | "running" | "completed" | "incomplete" | "interrupted" | "redone";

export interface SessionEvent {
  seq: number;
  t: number;
  wall?: string;
  kind: string;
  data: Record<string, unknown>;
}

/** What the operator screen shows: which object goes to which mark. */
export interface ServerInstruction {
  step: number;
  of: number;
  object: string;
  grasp_angle_deg: number;
  from_mark: string;
  to_mark: string;
  text: string;
}

export interface Split {
  step: number;
  /** Session time of the mark (s). */
  t: number;
  /** Since the previous mark (or the start). */
  split_s: number;
}

export interface CountingError {
  seq: number;
  t: number;
  note: string;
}

/** A session as the list endpoints give it (``SessionSummary``). */
export interface StudySession {
  id: number;
  participant_id: number;
  ordinal: number;
  attempt: number;
  mode: Mode;
  set_index: number;
  /** permutation[k]: the near-row column (0..2) object k starts on. */
  permutation: number[];
  /** The objects on the near-row marks N1 N2 N3 (left to right) at the start. */
  near_row: string[];
  start_number: number;
  status: SessionStatus;
  started_at: string | null;
  stopped_at: string | null;
  /** The session's time: session time of the sixth mark (null unless completed). */
  duration_s: number | null;
  /** Session time when Stop was pressed. */
  stop_s: number | null;
  counting_errors: number;
  marks: number;
  /** The session's MCAP recordings (docs/recording.md): one per start or resume. */
  recordings: string[];
}

/** ``GET /api/sessions/{id}`` and the session actions (``SessionDetail``). */
export interface SessionDetail extends StudySession {
  participant_code: string;
  /** null when all six actions are marked. */
  instruction: ServerInstruction | null;
  /** The live marks (undone ones left out). */
  splits: Split[];
  /** Counting errors that are not undone, with their newest note. */
  counting_error_list: CountingError[];
  /** Running, with a mark or counting error to undo. */
  can_undo: boolean;
  events: SessionEvent[];
  /** The first numbers of the dual task. */
  counting: number[];
}

export interface Participant {
  id: number;
  code: string;
  index: number;
  seed: number;
  first_mode: Mode;
  notes: string;
  created_at: string;
  /** Completed sessions (of ``total``). */
  completed: number;
  total: number;
}

export interface ParticipantDetail extends Participant {
  /** Every attempt, in schedule order. */
  schedule: StudySession[];
  next_session: StudySession | null;
}

export interface ResultRow {
  participant_id: number;
  participant_code: string;
  mode: Mode;
  n: number;
  n_used: number;
  mean_s: number | null;
  sd_s: number | null;
  times_s: number[];
}

export interface ParticipantResult {
  participant_id: number;
  participant_code: string;
  shared: ResultRow;
  manual: ResultRow;
  /** (manual − shared) / manual × 100 */
  improvement_pct: number | null;
}

export interface Results {
  participants: ParticipantResult[];
  overall_improvement_pct: number | null;
}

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
  next: StudySession | null;
  running: StudySession | null;
  interrupted: StudySession[];
  /** Stopped before the sixth mark: not counted until redone. */
  incomplete: StudySession[];
}

/** Counts completed sessions and finds the next one to run (lowest scheduled ordinal). */
export function progress(sessions: readonly StudySession[]): Progress {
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

/** ``GET /api/sessions/{id}/recordings/{n}/timeline``: seconds since the first message. */
export interface RecordingTimeline {
  file: string;
  start_ns: number;
  duration_s: number;
  complete: boolean;
  frames: number[];
  estimate: {
    t: number[];
    p: (number | null)[];
    entropy: (number | null)[];
    mutual_info: (number | null)[];
    data_uncertainty: (number | null)[];
    target: string[];
  };
  wrist: { t: number[]; commanded: (number | null)[]; actual: (number | null)[] };
  autonomy: { t: number; state: string; reason: string | null }[];
  keys: { t: number; type: string; key: string | null; source: string | null }[];
  marks: { t: number; kind: string; session_t: number; data: Record<string, unknown> }[];
}
