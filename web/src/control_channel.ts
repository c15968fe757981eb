// The page's side of the control socket: the socket itself lives in a Web Worker
// (control_worker.ts) that also sends the heartbeats, so they keep their pace while the
// page is busy drawing. The page only posts its messages and an "alive" ping.

import { loginUrl } from "./common/http";
import type { ConnState } from "./ws";
import { WS_UNAUTHORIZED, wsUrl } from "./ws";

export interface ChannelOptions {
  path: string;
  onMessage: (data: string) => void;
  onState?: (state: ConnState) => void;
}

export class ControlChannel {
  private readonly worker: Worker;
  private current: ConnState = "closed";
  private alive: number | null = null;

  constructor(private readonly opts: ChannelOptions) {
    this.worker = new Worker(new URL("./control_worker.ts", import.meta.url), { type: "module" });
    this.worker.onmessage = (ev: MessageEvent<{ kind: string; state?: ConnState; data?: string; code?: number }>) => {
      const m = ev.data;
      if (m.kind === "message" && typeof m.data === "string") this.opts.onMessage(m.data);
      else if (m.kind === "state" && m.state !== undefined) this.setState(m.state);
      else if (m.kind === "closed" && m.code === WS_UNAUTHORIZED) window.location.assign(loginUrl());
    };
  }

  get state(): ConnState {
    return this.current;
  }

  start(): void {
    this.worker.postMessage({ kind: "start", url: wsUrl(this.opts.path) });
    if (this.alive === null) {
      this.alive = window.setInterval(() => this.worker.postMessage({ kind: "alive" }), 100);
    }
  }

  stop(): void {
    this.worker.postMessage({ kind: "stop" });
    if (this.alive !== null) window.clearInterval(this.alive);
    this.alive = null;
    this.setState("closed");
  }

  /** Queue a message for the socket; false while it is not open (the message is dropped). */
  send(msg: unknown): boolean {
    if (this.current !== "open") return false;
    this.worker.postMessage({ kind: "send", msg });
    return true;
  }

  private setState(s: ConnState): void {
    if (s === this.current) return;
    this.current = s;
    this.opts.onState?.(s);
  }
}
