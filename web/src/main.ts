// Operator console: wires the sockets, the keyboard and the panels together.

import "./style.css";
import "./common/pages.css";
import { getHealth, getSettings } from "./api";
import { CameraView } from "./camera";
import { ConsoleView, RateMeter } from "./console";
import { byTestId, setData, setLine, setText } from "./dom";
import { WristGauge } from "./gauge";
import { ControlChannel } from "./control_channel";
import { ManualControl, attachHoldButton, attachKeyboard } from "./keyboard";
import { RecordToggle } from "./recording";
import { SettingsPanel } from "./settings";
import { StatusLine } from "./status";
import { Traces } from "./traces";
import { ActionLog, ReleaseWatch } from "./actionlog";
import { attachShortcuts } from "./help";
import { StudyBanner } from "./studybanner";
import {
  PROTOCOL_VERSION,
  effectiveTheta,
  emergencyStop,
  parseServerMessage,
  rearm,
  scriptedRun,
  selectTarget,
  stopRun,
  TELEMETRY_PATH,
  telemetryCredit,
  telemetryView,
} from "./wire";
import type { HelloMessage, TargetInfo, TelemetryView } from "./wire";
import type { ControlReply, Me, TelemetryMessage, ViewPreset } from "./generated/protocol";
import { ReconnectingSocket } from "./ws";
import type { ConnState } from "./ws";
import { canControl, getMe, renderNav } from "./common/auth";
import { HttpError } from "./common/http";
import { LeaseWidget } from "./common/lease";

function kbd(text: string): HTMLElement {
  const k = document.createElement("kbd");
  k.textContent = text;
  return k;
}

function showConn(id: string): (s: ConnState) => void {
  const el = byTestId(id);
  return (s) => setData(el, "state", s);
}

/** The longest the page waits after the 3-D view's load for it to say it has started. */
const START_CAP_MS = 8000;
/** A 3-D view whose socket closed and stays closed is loaded again after this, doubling
 *  up to RELOAD_MAX_MS while it stays away. */
const RELOAD_FIRST_MS = 2000;
const RELOAD_MAX_MS = 30_000;
/** localStorage key: "true" while the operator keeps the 3-D view hidden. */
const VIEW_HIDDEN_KEY = "grasp.view3d.hidden";

/** The embedded 3-D view and its camera presets. A preset reloads the iframe with
 *  Viser's initialCameraPosition / initialCameraLookAt URL parameters, so it moves this
 *  viewer's camera only; the first preset is the server's default view.
 *
 *  The frame is sandboxed (`sandbox="allow-scripts"`, an opaque origin): Chromium runs
 *  it in its own renderer process, so Viser's software-GL frames do not run on this
 *  page's main thread and delay its key events and telemetry. This page cannot reach
 *  into it; the script the server puts at the top of Viser's page posts what the page
 *  needs: `started`, `connected`, `closed` (server/view3d/frame_script.py). */
class ViserFrame {
  private readonly frame = byTestId<HTMLIFrameElement>("viser-frame");
  private readonly missing = byTestId("viser-missing");
  private readonly off = byTestId("viser-off");
  private readonly toggle = byTestId<HTMLButtonElement>("view-toggle");
  private readonly presetsEl = byTestId("view-presets");
  /** The operator hid the view (remembered by this browser): no frame is loaded, so it
   *  costs no CPU; the presets and the reload on a closed socket wait for Show. */
  private hiddenByOperator = readHidden();
  private base: URL | null = null;
  private presets: ViewPreset[] = [];
  private current = 0;
  private reloadTimer: number | null = null;
  private reloadDelayMs = RELOAD_FIRST_MS;
  private markStarted: () => void = () => {};
  /** Resolves once the first 3-D view has started (its frame says so, or START_CAP_MS
   *  after its load), or at once when the server has none. */
  readonly started: Promise<void> = new Promise((resolve) => {
    this.markStarted = resolve;
  });

  constructor() {
    this.toggle.addEventListener("click", () => {
      this.setHidden(!this.hiddenByOperator);
      this.toggle.blur();
    });
    window.addEventListener("message", (ev) => {
      if (ev.source === null || ev.source !== this.frame.contentWindow) return;
      const state: unknown = (ev.data as { graspView?: unknown } | null)?.graspView;
      if (state === "started") this.setStarted();
      else if (state === "connected") this.connected();
      else if (state === "closed") this.closed();
    });
  }

  private setStarted(): void {
    if (this.frame.dataset["started"] === "true") return;
    this.frame.dataset["started"] = "true";
    this.markStarted();
  }

  private connected(): void {
    this.frame.dataset["socket"] = "open";
    this.reloadDelayMs = RELOAD_FIRST_MS;
    if (this.reloadTimer !== null) window.clearTimeout(this.reloadTimer);
    this.reloadTimer = null;
  }

  /** Viser's socket closed. Its client retries only while its frame has the focus, and
   *  its ticket admits one socket: unless it is back soon, load the frame again (a new
   *  ticket), backing off while the view stays away. */
  private closed(): void {
    this.frame.dataset["socket"] = "closed";
    if (this.reloadTimer !== null || this.hiddenByOperator) return;
    this.reloadTimer = window.setTimeout(() => {
      this.reloadTimer = null;
      this.reloadDelayMs = Math.min(this.reloadDelayMs * 2, RELOAD_MAX_MS);
      this.load(true);
    }, this.reloadDelayMs);
  }

  /** Hide the view (unload its frame) or show it again (a fresh ticket), and remember
   *  the choice in this browser. */
  private setHidden(hidden: boolean): void {
    this.hiddenByOperator = hidden;
    try {
      if (hidden) window.localStorage.setItem(VIEW_HIDDEN_KEY, "true");
      else window.localStorage.removeItem(VIEW_HIDDEN_KEY);
    } catch {
      // storage refused (private mode): the choice lasts until the page reloads
    }
    this.apply();
    if (!hidden) this.load(true);
  }

  /** Frame, placeholder and button as the view's availability and the choice say. */
  private apply(): void {
    const available = this.base !== null;
    const hidden = this.hiddenByOperator;
    this.toggle.hidden = !available;
    this.toggle.textContent = hidden ? "Show" : "Hide";
    this.toggle.setAttribute("aria-pressed", String(hidden));
    this.toggle.title = hidden ? "draw the 3-D view again" : "hide the 3-D view (this browser remembers it)";
    this.missing.hidden = available;
    this.off.hidden = !(available && hidden);
    this.frame.hidden = !available || hidden;
    this.presetsEl.hidden = hidden;
    if (hidden) {
      if (this.reloadTimer !== null) window.clearTimeout(this.reloadTimer);
      this.reloadTimer = null;
      if (this.frame.getAttribute("src") !== null) this.frame.src = "about:blank"; // unloads Viser: nothing draws
      delete this.frame.dataset["socket"];
      this.markStarted(); // nothing to wait for before the control socket opens
    }
  }

  show(url: string | null, presets: ViewPreset[]): void {
    if (url === null) {
      this.markStarted();
      this.base = null;
      this.presetsEl.replaceChildren();
      this.apply();
      return;
    }
    const u = new URL(url, window.location.href);
    // A server bound to all interfaces reports 0.0.0.0; reach it under the page's host.
    if (u.hostname === "0.0.0.0" || u.hostname === "") u.hostname = window.location.hostname;
    this.base = u;
    if (presets.map((x) => x.name).join() !== this.presets.map((x) => x.name).join()) {
      this.presets = presets;
      this.current = 0;
      this.presetsEl.replaceChildren(
        ...presets.map((pr, i) => {
          const b = document.createElement("button");
          b.type = "button";
          b.textContent = pr.name;
          b.dataset["testid"] = `view-preset-${i}`;
          b.title = `camera: ${pr.name}`;
          b.addEventListener("click", () => {
            this.current = i;
            this.load();
            b.blur();
          });
          return b;
        }),
      );
    }
    this.apply();
    this.load(); // not while the operator keeps the view hidden (load checks)
  }

  /** Point the frame at the view (with the current preset); `again`: even when it
   *  shows that address already. Each load is a fresh ticket (server/view3d/tickets.py). */
  private load(again = false): void {
    if (this.base === null || this.hiddenByOperator) return;
    const u = new URL(this.base.toString());
    const pr = this.presets[this.current];
    if (pr !== undefined && this.current > 0) {
      u.searchParams.set("initialCameraPosition", pr.position.join(","));
      u.searchParams.set("initialCameraLookAt", pr.look_at.join(","));
    }
    const src = u.toString();
    if (again || this.frame.src !== src) {
      if (this.frame.dataset["started"] !== "true") {
        this.frame.addEventListener(
          "load",
          () => window.setTimeout(() => this.setStarted(), START_CAP_MS),
          { once: true },
        );
      }
      this.frame.src = src;
    }
    this.presetsEl.querySelectorAll("button").forEach((b, i) => b.classList.toggle("on", i === this.current));
  }
}

function readHidden(): boolean {
  try {
    return window.localStorage.getItem(VIEW_HIDDEN_KEY) === "true";
  } catch {
    return false;
  }
}

/** What an operator can do about each health warning (the server names the symptom). */
function healthAdvice(why: string[]): string[] {
  const todo = new Set<string>();
  for (const w of why) {
    if (/control loop at .* Hz, below|overran their period/.test(w)) {
      todo.add("the computer is too busy: close other programs, or restart the console at a lower rate (grasp serve --rate 20)");
    } else if (/^camera at /.test(w)) {
      todo.add("check the camera's cable and light; a covered or unplugged camera sends no frames");
    } else if (/^not recording: /.test(w)) {
      todo.add("free disk space or fix the recordings folder's permissions, then start recording again");
    }
  }
  return [...todo];
}

/** Server refusals in the operator's words (the server speaks to API clients too). */
function controlError(error: string): string {
  const lease = /^refused: (.+) holds the control lease/.exec(error);
  if (lease !== null) {
    const who = lease[1] === "nobody" ? "Nobody" : lease[1];
    return `${who} has control of the arm: use "Request control" (top bar) to ask for it`;
  }
  if (error.startsWith("emergency stop is on")) {
    return "emergency stop is on: nothing moves until you press Re-arm (red banner under the top bar)";
  }
  return error;
}

class TargetPicker {
  private readonly el = byTestId("target-picker");
  private targets: TargetInfo[] = [];

  constructor(
    private readonly send: (i: number) => void,
    private readonly refuse: (why: string) => void,
  ) {}

  show(targets: TargetInfo[]): void {
    const same =
      targets.length === this.targets.length && targets.every((t, i) => t.name === this.targets[i]?.name);
    if (same) return;
    this.targets = targets;
    // The help overlay names the keys there are, not 1–9.
    const n = targets.length;
    byTestId("help-targets-keys").replaceChildren(
      ...(n > 1 ? [kbd("1"), "–", kbd(String(n))] : n === 1 ? [kbd("1")] : []),
    );
    setText(
      byTestId("help-targets"),
      n === 0
        ? "no simulated user on this server (reaches need --devices sim)"
        : `demo: the simulated user reaches for that target (${targets.map((t) => `${t.index + 1} ${t.name}`).join(", ")})`,
    );
    this.el.replaceChildren(
      ...targets.map((t) => {
        const b = document.createElement("button");
        b.type = "button";
        b.dataset["testid"] = `target-btn-${t.index}`;
        b.dataset["index"] = String(t.index);
        b.title = `grasp angle ${t.grasp_angle_deg.toFixed(0)}°`;
        const k = document.createElement("kbd");
        k.textContent = String(t.index + 1);
        b.append(k, t.name);
        b.addEventListener("click", () => {
          this.pick(t.index);
          b.blur();
        });
        return b;
      }),
    );
  }

  /** Number key or click: 0-based index; a key without a target says which keys work. */
  pick(index: number): void {
    if (!this.targets.some((t) => t.index === index)) {
      const n = this.targets.length;
      this.refuse(
        n === 0
          ? `key ${index + 1}: this server has no simulated user to reach for targets`
          : `key ${index + 1} does nothing: there ${n === 1 ? "is 1 target (key 1)" : `are ${n} targets (keys 1–${n})`}`,
      );
      return;
    }
    this.send(index);
  }

  /** Highlight the object the simulated user is reaching for. */
  reaching(index: number | null): void {
    for (const b of this.el.querySelectorAll<HTMLElement>("button")) {
      b.classList.toggle("on", index !== null && b.dataset["index"] === String(index));
    }
  }
}

/** Observers watch read-only: every control is disabled and no control socket opens. */
function readOnly(): void {
  document.body.classList.add("observer");
  for (const el of document.querySelectorAll<HTMLButtonElement | HTMLInputElement | HTMLSelectElement>(
    ".manual button, .demo button, .settings button, .settings input, .settings select",
  )) {
    el.disabled = true;
  }
  setData(byTestId("conn-control"), "state", "off");
  setText(byTestId("conn-control"), "view only");
  byTestId("conn-control").title = "you watch read-only: observers send no control (not a fault)";
}

function main(me: Me | null): void {
  renderNav(byTestId("nav"), "console", me);
  const mayControl = canControl(me);
  const traces = new Traces(byTestId("trace-uncertainty"), byTestId("trace-probability"));
  const view = new ConsoleView(new WristGauge(byTestId("wrist-gauge")));
  const status = new StatusLine(byTestId("settings-status"));
  const settings = new SettingsPanel(status);
  const record = new RecordToggle(mayControl);
  void record.refresh();
  window.setInterval(() => void record.refresh(), 5000); // sessions start and stop it too
  const rate = new RateMeter();
  const banner = new StudyBanner((s) =>
    settings.lock(
      s === null
        ? null
        : `study session ${s.participant_code} #${s.ordinal + 1} (${s.mode} control) is running: mode, θ, model and override hold stay as it started them; stop the session to change them`,
    ),
  );
  let loopHz: number | null = null;

  // The control socket and its heartbeats live in a Web Worker (control_channel.ts).
  const control = new ControlChannel({
    path: "/ws/control",
    onMessage: (data) => {
      try {
        const reply = JSON.parse(data) as ControlReply;
        // The server's fail-safe released keys (our messages arrived late): show it and
        // press again what is still held down here.
        if (reply.type === "ack" && reply.released !== undefined && reply.released.length > 0) {
          manual.serverReleased(reply.released);
        }
        if ((reply.type === "ack" && !reply.ok) || reply.type === "error") {
          const error = reply.error ?? "rejected";
          // a refusal because of the emergency stop clears at re-arm
          let seenStop = false;
          const reArmed = (): boolean => {
            if (latest?.estop === true) seenStop = true;
            return seenStop && latest?.estop === false;
          };
          const estopRefusal = error.startsWith("emergency stop is on");
          status.show(controlError(error), { error: true, ...(estopRefusal ? { until: reArmed } : {}) });
        }
      } catch {
        // not JSON: nothing to show
      }
    },
    onState: (s) => {
      setData(byTestId("conn-control"), "state", s);
      // A fresh connection starts with nothing held; the worker sends the heartbeats.
      if (s === "open") manual.releaseAll();
    },
  });
  const manual = new ManualControl((msg) => control.send(msg));
  const heldEl = byTestId("held-keys");
  manual.onChange((held) => {
    const keys = [...held].sort().join(" ");
    setData(heldEl, "held", keys);
    setLine(heldEl, keys === "" ? "" : `holding: ${keys}`);
    byTestId("btn-left").classList.toggle("pressed", held.has("left"));
    byTestId("btn-right").classList.toggle("pressed", held.has("right"));
  });
  manual.onServerRelease((released, again) => {
    const keys = released.join(" ");
    setData(heldEl, "serverReleased", keys);
    const n = Number(heldEl.dataset["reasserted"] ?? "0") + again.length;
    setData(heldEl, "reasserted", String(n));
    status.show(
      `the arm stopped ${keys}: no heartbeat reached it in time` +
        (again.length > 0 ? ` — still held, pressed again` : ` — released`),
      { error: true },
    );
  });
  attachHoldButton(byTestId("btn-left"), manual, "left");
  attachHoldButton(byTestId("btn-right"), manual, "right");
  const grip = byTestId<HTMLButtonElement>("btn-gripper");
  grip.addEventListener("click", () => {
    manual.tap("space");
    grip.blur();
  });

  const picker = new TargetPicker(
    (i) => control.send(selectTarget(i)),
    (why) => status.show(why, { error: true }),
  );
  const run = byTestId<HTMLButtonElement>("scripted-run");
  run.addEventListener("click", () => {
    control.send(scriptedRun());
    run.blur();
  });
  const stop = byTestId<HTMLButtonElement>("stop-run");
  stop.addEventListener("click", () => {
    control.send(stopRun());
    stop.blur();
  });
  if (mayControl) attachKeyboard(manual, { onDigit: (i) => picker.pick(i) });

  // Emergency stop: the button or Esc; only Re-arm ends it.
  const actionLog = new ActionLog(byTestId("action-log"));
  const estop = (): void => {
    manual.releaseAll();
    control.send(emergencyStop());
  };
  const estopBtn = byTestId<HTMLButtonElement>("estop");
  estopBtn.addEventListener("click", () => {
    estop();
    estopBtn.blur();
  });
  const rearmBtn = byTestId<HTMLButtonElement>("rearm");
  rearmBtn.addEventListener("click", () => {
    control.send(rearm());
    rearmBtn.blur();
  });
  attachShortcuts(mayControl ? { onEmergencyStop: estop } : {});
  const releases = new ReleaseWatch(() => {
    actionLog.add("released", "the server released the arrow key you hold (no heartbeat in time): let go and press it again");
    setData(heldEl, "released", "true");
    setLine(heldEl, "released by the server: let go and press it again");
  });
  manual.onChange(() => setData(heldEl, "released", "false"));
  const viser = new ViserFrame();

  let latest: TelemetryView | null = null;
  let shownEstop: boolean | null = null;
  let latestAt = 0;
  let scheduled = false;
  const paint = (): void => {
    scheduled = false;
    if (latest === null) return;
    const now = performance.now();
    view.render(latest, rate.hz(now), now - latestAt, loopHz);
    settings.reflect(latest.theta, latest.mode);
    // A message about the moment before an emergency stop or a re-arm is over.
    if (shownEstop !== null && shownEstop !== latest.estop) status.clear();
    shownEstop = latest.estop;
    status.check();
    document.body.classList.toggle("estopped", latest.estop);
    byTestId("estop-banner").hidden = !latest.estop;
    banner.mode(latest.mode);
  };
  const onHello = (h: HelloMessage): void => {
    if (h.protocol_version !== PROTOCOL_VERSION) {
      status.show(`server speaks protocol ${h.protocol_version}, this page ${PROTOCOL_VERSION}: rebuild the web client`, {
        error: true,
        ttlMs: 0,
      });
    }
    loopHz = loopHz ?? h.rate_hz;
    // A recording played back (grasp replay --serve): say so, nothing to control.
    const replay = h.replay ?? null;
    byTestId("replay-banner").hidden = replay === null;
    setText(byTestId("replay-banner-text"), replay ?? "");
    document.body.dataset["replay"] = String(replay !== null);
    settings.apply(h.settings);
    picker.show(h.targets);
    viser.show(h.viser_url, h.view_presets ?? []);
    setData(byTestId("camera-view"), "available", String(h.camera));
    if (!h.camera) setText(byTestId("camera-frame-count"), "no camera on this server");
  };

  // Without a live stream every number on the page is old: say so. "Live" means the
  // socket is open and a tick arrived within the last second (the loop may stall
  // while the socket stays open).
  const telemetryConn = showConn("conn-telemetry");
  const ageEl = byTestId("telemetry-age");
  const STALE_MS = 1000;
  const checkStale = (): void => {
    const now = performance.now();
    const silent = latest === null || now - latestAt > STALE_MS;
    document.body.classList.toggle("stale", telemetry.state !== "open" || silent);
    if (latest !== null) setText(ageEl, (now - latestAt).toFixed(0));
  };
  window.setInterval(checkStale, 250);
  const telemetry = new ReconnectingSocket({
    // Flow control (wire.ts): each telemetry message handled is answered with a credit,
    // so the server never queues stale ticks here while this thread is busy.
    path: TELEMETRY_PATH,
    onState: (s) => {
      telemetryConn(s);
      checkStale();
    },
    onMessage: (data) => {
      if (typeof data !== "string") return;
      const msg = parseServerMessage(data);
      if (msg === null) return;
      if (msg.type === "hello") {
        onHello(msg);
        return;
      }
      if (msg.type === "error") {
        status.show(`telemetry: ${msg.error}`, { error: true });
        return;
      }
      try {
        onTelemetry(msg);
      } finally {
        telemetry.send(telemetryCredit()); // handled (or failed): the next may come
      }
    },
  });
  function onTelemetry(msg: TelemetryMessage): void {
    const m = telemetryView(msg);
    latest = m;
    latestAt = performance.now();
    rate.tick(latestAt);
    traces.push({ ...m, theta: effectiveTheta(m.theta, m.mode) });
    actionLog.observe(m);
    releases.observe(m, manual.heldKeys.some((k) => k !== "space"));
    picker.reaching(msg.reach.active ? msg.reach.target : null);
    if (document.body.classList.contains("stale")) checkStale();
    if (!scheduled) {
      scheduled = true;
      requestAnimationFrame(paint);
    }
  }
  telemetry.start();
  // The control socket opens (and the page says "control: open") once the 3-D view has
  // started, so that an operator's first key press does not compete with its start-up
  // for the CPU; at most CONTROL_WAIT_MS after the page started, e.g. without telemetry.
  const CONTROL_WAIT_MS = 10_000;
  if (mayControl) {
    let controlStarted = false;
    const startControl = (): void => {
      if (controlStarted) return;
      controlStarted = true;
      control.start();
    };
    void viser.started.then(startControl);
    window.setTimeout(startControl, CONTROL_WAIT_MS);
  } else readOnly();
  const lease = me === null ? null : new LeaseWidget(me, (msg) => status.show(msg, { error: true }));

  const camera = new CameraView(byTestId<HTMLCanvasElement>("camera-view"), (n) =>
    setText(byTestId("camera-frame-count"), `${n} frames`),
  );
  camera.connect("/ws/camera", showConn("conn-camera"));

  // Health (measured loop rate, device state) and settings (another operator may
  // change them), refreshed every 2 s.
  const healthEl = byTestId("health");
  const poll = (): void => {
    lease?.refresh();
    banner.poll();
    if (!settings.busy) {
      getSettings()
        .then((s) => {
          if (!settings.busy) settings.apply(s);
        })
        .catch(() => {}); // unreachable server: the health line says so
    }
    getHealth()
      .then((h) => {
        loopHz = h.loop_rate_hz;
        setData(healthEl, "status", h.status);
        // Degraded also when the loop, its overruns or the camera fall below their
        // configured values (h.warnings), not only on device faults.
        const why = [...h.faults, ...(h.warnings ?? [])];
        const todo = healthAdvice(why);
        // One line (the whole text is the tooltip): what to do first, then why.
        setText(
          healthEl,
          `${h.status} · ${h.devices}${todo.length > 0 ? ` · ${todo.join("; ")}` : ""}${why.length > 0 ? ` · ${why.join(", ")}` : ""}`,
        );
        healthEl.title = [...why, ...todo].join("\n");
      })
      .catch(() => {
        setData(healthEl, "status", "unreachable");
        setText(healthEl, "server unreachable");
      });
  };
  poll();
  window.setInterval(poll, 2000);
}

// Without access control on the server (/api/me answers 404) everyone may control.
// A 401 has already sent the browser to the sign-in page.
function boot(): void {
  getMe().then(main, (e: unknown) => {
    if (e instanceof HttpError && e.status === 401) return;
    const status = byTestId("settings-status");
    setText(status, `cannot tell who is signed in (${e instanceof Error ? e.message : String(e)}); retrying`);
    status.classList.add("error");
    window.setTimeout(boot, 2000);
  });
}

boot();
