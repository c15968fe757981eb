// The status line beside the settings: refusals, errors and confirmations in plain
// words. A message describes a moment or a state, so none stays up for good: each
// expires (errors after ERROR_MS, confirmations after INFO_MS) and one that describes a
// state also clears as soon as that state ends (`until`, checked on every repaint).

import { setData, setLine } from "./dom";

export const ERROR_MS = 10_000;
export const INFO_MS = 4_000;

export interface StatusOptions {
  /** Red, for refusals and faults. */
  error?: boolean;
  /** Milliseconds before it clears by itself; 0 keeps it until replaced. Defaults to
   *  ERROR_MS for errors, INFO_MS otherwise. */
  ttlMs?: number;
  /** The message clears as soon as this returns true (the state it describes ended). */
  until?: () => boolean;
}

export class StatusLine {
  private timer: number | null = null;
  private until: (() => boolean) | null = null;
  private shown = 0;

  constructor(private readonly el: HTMLElement) {}

  /** Show ``text``. The same refusal again counts up (`data-count`) and flashes, so a
   *  repeated press is seen to be refused too. */
  show(text: string, opts: StatusOptions = {}): void {
    const error = opts.error ?? false;
    const same = this.el.textContent === text && this.el.classList.contains("error") === error;
    this.shown = same ? this.shown + 1 : 1;
    setLine(this.el, text);
    this.el.classList.toggle("error", error);
    setData(this.el, "count", String(this.shown));
    // restart the flash animation (an attribute: the class list stays the state's)
    delete this.el.dataset["flash"];
    void this.el.offsetWidth;
    this.el.dataset["flash"] = "";
    if (this.timer !== null) window.clearTimeout(this.timer);
    this.timer = null;
    const ttl = opts.ttlMs ?? (error ? ERROR_MS : INFO_MS);
    if (ttl > 0) this.timer = window.setTimeout(() => this.clear(), ttl);
    this.until = opts.until ?? null;
  }

  /** Clear the message if the state it describes has ended. */
  check(): void {
    if (this.until !== null && this.until()) this.clear();
  }

  clear(): void {
    if (this.timer !== null) window.clearTimeout(this.timer);
    this.timer = null;
    this.until = null;
    this.shown = 0;
    setLine(this.el, "");
    this.el.classList.remove("error");
    delete this.el.dataset["flash"];
    setData(this.el, "count", "0");
  }
}
