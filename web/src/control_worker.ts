// The control WebSocket, owned by a dedicated Web Worker: heartbeats go out from here on
// the worker's own timer, so the page's rendering (traces, the 3-D view, layout) cannot
// delay them and make the server's fail-safe release a held key.
//
// The page must prove it is alive: it posts {kind: "alive"} every 100 ms; when none came
// for MAIN_STALL_MS the worker stops sending heartbeats, so a frozen page (whose keyup
// would never be processed) still lets the server stop the wrist within that bound plus
// the server's heartbeat timeout.
//
// page → worker: {kind: "start", url} | {kind: "send", msg} | {kind: "alive"} | {kind: "stop"}
// worker → page: {kind: "state", state} | {kind: "message", data} | {kind: "closed", code}

const HEARTBEAT_MS = 100;
export const MAIN_STALL_MS = 1000;
const WS_UNAUTHORIZED = 4401;
const WS_FORBIDDEN = 4403;

type ToWorker =
  | { kind: "start"; url: string }
  | { kind: "send"; msg: unknown }
  | { kind: "alive" }
  | { kind: "stop" };

interface Scope {
  postMessage(msg: unknown): void;
  onmessage: ((ev: MessageEvent<ToWorker>) => void) | null;
}

const scope = self as unknown as Scope;
let ws: WebSocket | null = null;
let url = "";
let stopped = true;
let delay = 250;
let lastAlive = 0;
let beat: ReturnType<typeof setInterval> | null = null;
let retry: ReturnType<typeof setTimeout> | null = null;

function post(msg: unknown): void {
  scope.postMessage(msg);
}

function send(msg: unknown): boolean {
  if (ws === null || ws.readyState !== WebSocket.OPEN) return false;
  ws.send(JSON.stringify(msg));
  return true;
}

function connect(): void {
  post({ kind: "state", state: "connecting" });
  const sock = new WebSocket(url);
  ws = sock;
  sock.onopen = () => {
    delay = 250;
    post({ kind: "state", state: "open" });
  };
  sock.onmessage = (ev: MessageEvent<string>) => post({ kind: "message", data: ev.data });
  sock.onclose = (ev: CloseEvent) => {
    if (ws !== sock) return;
    ws = null;
    if (ev.code === WS_UNAUTHORIZED || ev.code === WS_FORBIDDEN) stopped = true;
    post({ kind: "state", state: "closed" });
    post({ kind: "closed", code: ev.code });
    if (!stopped) {
      const wait = Math.min(delay, 4000) * (0.8 + 0.4 * Math.random());
      delay = Math.min(delay * 2, 4000);
      retry = setTimeout(() => {
        retry = null;
        if (!stopped) connect();
      }, wait);
    }
  };
  sock.onerror = () => sock.close();
}

scope.onmessage = (ev: MessageEvent<ToWorker>) => {
  const m = ev.data;
  if (m.kind === "start") {
    url = m.url;
    lastAlive = performance.now();
    if (!stopped) return;
    stopped = false;
    connect();
    beat = setInterval(() => {
      if (performance.now() - lastAlive <= MAIN_STALL_MS) send({ type: "heartbeat" });
    }, HEARTBEAT_MS);
  } else if (m.kind === "send") {
    lastAlive = performance.now();
    if (!send(m.msg)) post({ kind: "dropped" });
  } else if (m.kind === "alive") {
    lastAlive = performance.now();
  } else {
    stopped = true;
    if (beat !== null) clearInterval(beat);
    if (retry !== null) clearTimeout(retry);
    beat = null;
    retry = null;
    ws?.close();
    ws = null;
  }
};
