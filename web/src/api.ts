// REST calls to the console backend, through the shared JSON helper (common/http.ts):
// a 401 sends the browser to the sign-in page, other errors carry the server's reason.

import { get, request } from "./common/http";
import type { Health, Settings, SettingsUpdate } from "./generated/protocol";

export const getHealth = (): Promise<Health> => get<Health>("/api/health");

export const getSettings = (): Promise<Settings> => get<Settings>("/api/settings");

export const putSettings = (patch: SettingsUpdate): Promise<Settings> =>
  request<Settings>("PUT", "/api/settings", patch);

/** A run folder under the console's runs_dir (GET /api/settings/runs). */
export interface RunInfo {
  name: string;
  kind: string;
  classes: string[];
  adapted_from: string | null;
  model_card: boolean;
  eval_accuracy: number | null;
  eval_ece: number | null;
}

export interface Runs {
  runs_dir: string;
  active: string | null;
  model: string;
  runs: RunInfo[];
}

export const getRuns = (): Promise<Runs> => get<Runs>("/api/settings/runs");

/** Switch the recognizer to a run folder (null: the shipped model). */
export const putRun = (run: string | null): Promise<Settings> =>
  request<Settings>("PUT", "/api/settings/run", { run });
