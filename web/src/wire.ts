// The single place that maps the backend's wire messages (types generated from
// server/wire/protocol.py into ./generated/protocol) onto what the panels show, and builds
// the messages the page sends. Rendering code only sees the view types below.

import type {
  AutonomyStateName,
  ControlMessage,
  HelloMessage,
  Key,
  Mode,
  ModelName,
  ServerMessage,
  Settings,
  SettingsUpdate,
  TargetInfo,
  TelemetryCredit,
  TelemetryMessage,
} from "./generated/protocol";
import { LIMITS, MODEL_NAMES, PROTOCOL_VERSION } from "./generated/protocol";

export type { AutonomyStateName, HelloMessage, Key, Mode, ModelName, Settings, SettingsUpdate, TargetInfo };
// Model names and setting ranges come from server/wire/vocabulary.py through the generator.
export { LIMITS, MODEL_NAMES, PROTOCOL_VERSION };

export interface TelemetryView {
  t: number;
  seq: number;
  frameId: number | null;
  frameAgeS: number | null;
  classNames: string[];
  /** Empty until the recognizer has produced its first estimate. */
  probs: number[];
  target: number | null;
  targetName: string | null;
  entropy: number | null;
  mutualInfo: number | null;
  dataUncertainty: number | null;
  pCalibrated: number | null;
  model: string | null;
  theta: number;
  mode: Mode;
  autonomy: AutonomyStateName;
  suspendedUntil: number | null;
  autonomyReason: string | null;
  /** The emergency stop is on: nothing moves until re-armed. */
  estop: boolean;
  wristCommandedDeg: number;
  wristSentDeg: number;
  wristActualDeg: number;
  gripperCommandedClosed: boolean;
  gripperClosed: boolean;
  latencyMs: Record<string, number>;
  overruns: number;
  faults: string[];
  devicesHealthy: boolean;
  /** A line about the simulated user's reach in the demo, or null. */
  activity: string | null;
}

export function telemetryView(m: TelemetryMessage): TelemetryView {
  const r = m.reach;
  let activity: string | null = null;
  if (r.active) {
    activity = `reaching for ${r.target_name ?? (r.target === null ? "?" : `#${r.target + 1}`)}`;
    if (r.run_position !== null && r.run_length !== null) {
      activity += ` · scripted run ${r.run_position + 1}/${r.run_length}`;
    }
  }
  return {
    t: m.t,
    seq: m.seq,
    frameId: m.frame_id,
    frameAgeS: m.frame_age_s,
    classNames: m.class_names,
    probs: m.probs ?? [],
    target: m.target,
    targetName: m.target_name ?? (m.target === null ? null : (m.class_names[m.target] ?? `#${m.target + 1}`)),
    entropy: m.entropy,
    mutualInfo: m.mutual_info,
    dataUncertainty: m.data_uncertainty,
    pCalibrated: m.p_calibrated,
    model: m.model,
    theta: m.threshold,
    mode: m.mode,
    autonomy: m.autonomy.state,
    suspendedUntil: m.autonomy.suspended_until,
    autonomyReason: m.autonomy.reason,
    estop: m.autonomy.estop ?? false,
    wristCommandedDeg: m.wrist.commanded_deg,
    wristSentDeg: m.wrist.sent_deg,
    wristActualDeg: m.wrist.actual_deg,
    gripperCommandedClosed: m.gripper.commanded_closed,
    gripperClosed: m.gripper.actual_closed,
    latencyMs: m.latency_ms,
    overruns: m.overruns,
    faults: m.faults,
    devicesHealthy: m.devices_healthy,
    activity,
  };
}

const SERVER_TYPES = new Set<string>(["hello", "telemetry", "error"]);

/** Parse one text frame from /ws/telemetry; null when it is not a known message. */
export function parseServerMessage(text: string): ServerMessage | null {
  let raw: unknown;
  try {
    raw = JSON.parse(text);
  } catch {
    return null;
  }
  if (raw === null || typeof raw !== "object") return null;
  const type = (raw as { type?: unknown }).type;
  return typeof type === "string" && SERVER_TYPES.has(type) ? (raw as ServerMessage) : null;
}

// /ws/telemetry with flow control: the server sends at most TELEMETRY_WINDOW telemetry
// messages the page has not answered with a credit, each the newest tick when sent, so a
// busy page (a long task, the 3-D view drawing) never catches up on a backlog of stale state.
export const TELEMETRY_WINDOW = 2;
export const TELEMETRY_PATH = `/ws/telemetry?window=${TELEMETRY_WINDOW}`;
export const telemetryCredit = (): TelemetryCredit => ({ type: "credit", n: 1 });

// Messages sent on /ws/control.
export const keyDown = (key: Key): ControlMessage => ({ type: "keydown", key });
export const keyUp = (key: Key): ControlMessage => ({ type: "keyup", key });
export const releaseAll = (): ControlMessage => ({ type: "release_all" });
export const heartbeat = (): ControlMessage => ({ type: "heartbeat" });
export const selectTarget = (target: number): ControlMessage => ({ type: "select_target", target });
export const scriptedRun = (): ControlMessage => ({ type: "scripted_run" });
export const stopRun = (): ControlMessage => ({ type: "stop_run" });
export const emergencyStop = (): ControlMessage => ({ type: "estop" });
export const rearm = (): ControlMessage => ({ type: "rearm" });

/** θ as the control loop uses it: 1 in manual mode (autonomy never acts). */
export function effectiveTheta(theta: number, mode: Mode): number {
  return mode === "manual" ? 1 : theta;
}

/** A server message's "class N" in the names the operator sees. */
export function nameClasses(text: string, names: readonly string[]): string {
  return text.replace(/\bclass (\d+)\b/g, (all, d: string) => {
    const name = names[Number(d)];
    return name === undefined ? all : `the ${name}`;
  });
}
