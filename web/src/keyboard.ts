// Manual control exactly as in the paper: space toggles the gripper; the left/right
// arrows rotate the wrist while held and stop on release. Auto-repeat is ignored, and
// losing window focus releases every held key. On-screen buttons drive the same logic.

import { heartbeat, keyDown, keyUp, releaseAll } from "./wire";
import type { ControlMessage } from "./generated/protocol";
import type { Key } from "./wire";

export type Send = (msg: ControlMessage) => boolean;

export class ManualControl {
  private readonly held = new Set<Key>();
  private heartbeatTimer: number | null = null;
  private readonly listeners = new Set<(held: ReadonlySet<Key>) => void>();
  private readonly releasedListeners = new Set<(released: readonly Key[], reasserted: readonly Key[]) => void>();

  constructor(private readonly send: Send) {}

  get heldKeys(): readonly Key[] {
    return [...this.held];
  }

  onChange(fn: (held: ReadonlySet<Key>) => void): void {
    this.listeners.add(fn);
  }

  /** A key went down. A second press of a held key (auto-repeat) sends nothing. */
  press(key: Key): void {
    if (this.held.has(key)) return;
    this.held.add(key);
    this.send(keyDown(key));
    this.changed();
  }

  release(key: Key): void {
    if (!this.held.delete(key)) return;
    this.send(keyUp(key));
    this.changed();
  }

  /** The gripper button: one press and release, i.e. one toggle. */
  tap(key: Key): void {
    if (this.held.has(key)) return;
    this.send(keyDown(key));
    this.send(keyUp(key));
  }

  /** The server released `keys` itself (its heartbeat timeout fired: our messages came
   *  too late). A key that is still down here is pressed again at once; returns the keys
   *  re-asserted so the page can say what happened. */
  serverReleased(keys: readonly Key[]): Key[] {
    const again = keys.filter((k) => this.held.has(k) && k !== "space");
    for (const k of again) this.send(keyDown(k));
    for (const fn of this.releasedListeners) fn(keys, again);
    return again;
  }

  onServerRelease(fn: (released: readonly Key[], reasserted: readonly Key[]) => void): void {
    this.releasedListeners.add(fn);
  }

  /** Focus lost / page hidden / socket reconnected: nothing may stay held. */
  releaseAll(): void {
    const had = this.held.size > 0;
    this.held.clear();
    this.send(releaseAll());
    if (had) this.changed();
  }

  startHeartbeat(periodMs = 100): void {
    this.stopHeartbeat();
    const beat = (): void => {
      this.send(heartbeat());
    };
    beat();
    this.heartbeatTimer = window.setInterval(beat, periodMs);
  }

  stopHeartbeat(): void {
    if (this.heartbeatTimer !== null) window.clearInterval(this.heartbeatTimer);
    this.heartbeatTimer = null;
  }

  private changed(): void {
    for (const fn of this.listeners) fn(this.held);
  }
}

const ARROWS: Record<string, "left" | "right"> = { ArrowLeft: "left", ArrowRight: "right" };

function isEditable(el: EventTarget | null): boolean {
  if (!(el instanceof HTMLElement)) return false;
  if (el.isContentEditable) return true;
  if (el instanceof HTMLTextAreaElement || el instanceof HTMLSelectElement) return true;
  if (el instanceof HTMLInputElement) return el.type !== "checkbox" && el.type !== "radio" && el.type !== "button";
  return false;
}

export interface KeyboardHooks {
  /** Number keys 1–9: pick that demo target (1-based index passed as 0-based); a key
   *  without a target is the hook's to refuse. */
  onDigit?: (index: number) => void;
}

/** Wire the window's keyboard and focus events to `control`. Returns a detach function. */
export function attachKeyboard(control: ManualControl, hooks: KeyboardHooks = {}, win: Window = window): () => void {
  const onKeyDown = (ev: KeyboardEvent): void => {
    if (isEditable(ev.target) || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    const arrow = ARROWS[ev.key];
    if (ev.code === "Space" || ev.key === " ") {
      ev.preventDefault(); // no page scroll, no click on a focused button
      if (!ev.repeat) control.press("space");
    } else if (arrow !== undefined) {
      ev.preventDefault();
      if (!ev.repeat) control.press(arrow);
    } else if (/^Digit[1-9]$/.test(ev.code) || /^[1-9]$/.test(ev.key)) {
      if (!ev.repeat) hooks.onDigit?.(Number(ev.key) - 1);
    }
  };
  const onKeyUp = (ev: KeyboardEvent): void => {
    const arrow = ARROWS[ev.key];
    // Released even when focus moved to a field meanwhile.
    if (arrow !== undefined) control.release(arrow);
    else if (ev.code === "Space" || ev.key === " ") {
      ev.preventDefault();
      control.release("space");
    }
  };
  const onBlur = (): void => control.releaseAll();
  const onVisibility = (): void => {
    if (win.document.visibilityState === "hidden") control.releaseAll();
  };
  win.addEventListener("keydown", onKeyDown, { capture: true });
  win.addEventListener("keyup", onKeyUp, { capture: true });
  win.addEventListener("blur", onBlur);
  win.addEventListener("pagehide", onBlur);
  win.document.addEventListener("visibilitychange", onVisibility);
  return () => {
    win.removeEventListener("keydown", onKeyDown, { capture: true });
    win.removeEventListener("keyup", onKeyUp, { capture: true });
    win.removeEventListener("blur", onBlur);
    win.removeEventListener("pagehide", onBlur);
    win.document.removeEventListener("visibilitychange", onVisibility);
  };
}

/** Touch/mouse buttons: rotate while the pointer is down on the button. */
export function attachHoldButton(btn: HTMLElement, control: ManualControl, key: "left" | "right"): void {
  btn.addEventListener("pointerdown", (ev) => {
    ev.preventDefault();
    // Touch pointers are captured implicitly; release so sliding off the button stops it.
    if (btn.hasPointerCapture(ev.pointerId)) btn.releasePointerCapture(ev.pointerId);
    control.press(key);
  });
  const up = (): void => control.release(key);
  for (const t of ["pointerup", "pointercancel", "pointerleave"]) btn.addEventListener(t, up);
  btn.addEventListener("contextmenu", (ev) => ev.preventDefault());
}
