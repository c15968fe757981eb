// The control lease widget on the console: who holds control, a pending request, why
// it changed by itself (its holder left), and the request / release / hand-over
// buttons (docs/security.md).

import { byTestId, setData, setText } from "../dom";
import { canControl } from "./auth";
import type { Lease as LeaseState, Me } from "../generated/protocol";
import { HttpError, get, post } from "./http";

export class LeaseWidget {
  private readonly root = byTestId("lease");
  private readonly holder = byTestId("lease-holder");
  private readonly pending = byTestId("lease-pending");
  /** Why the lease changed by itself (its holder left), until it changes again. */
  private readonly note = byTestId("lease-note");
  private readonly request = byTestId<HTMLButtonElement>("lease-request");
  private readonly release = byTestId<HTMLButtonElement>("lease-release");
  private readonly handover = byTestId<HTMLButtonElement>("lease-handover");
  private state: LeaseState | null = null;

  constructor(
    private readonly me: Me,
    private readonly onError: (msg: string) => void,
  ) {
    this.root.hidden = false;
    const may = canControl(me);
    this.request.hidden = !may;
    this.request.addEventListener("click", () => this.act("/api/lease/request", {}, this.request));
    this.release.addEventListener("click", () => this.act("/api/lease/release", {}, this.release));
    this.handover.addEventListener("click", () => {
      const to = this.state?.pending;
      if (to !== null && to !== undefined) this.act("/api/lease/handover", { to }, this.handover);
    });
  }

  /** True while this user holds the lease. */
  get mine(): boolean {
    return this.state !== null && this.state.holder === this.me.username;
  }

  refresh(): void {
    get<LeaseState>("/api/lease")
      .then((s) => this.show(s))
      .catch(() => {}); // the health line reports an unreachable server
  }

  private act(path: string, body: Record<string, unknown>, btn: HTMLButtonElement): void {
    btn.disabled = true;
    post<LeaseState>(path, body)
      .then((s) => this.show(s))
      .catch((e: unknown) => this.onError(`control lease: ${e instanceof HttpError ? e.message : String(e)}`))
      .finally(() => {
        btn.disabled = false;
        btn.blur();
      });
  }

  show(s: LeaseState): void {
    this.state = s;
    const mine = this.mine;
    setData(this.root, "mine", String(mine));
    setData(this.root, "holder", s.holder ?? "");
    setText(this.holder, s.holder === null ? "nobody" : mine ? `${s.holder} (you)` : s.holder);
    setText(this.pending, s.pending === null ? "" : `${s.pending} asks for control`);
    setText(this.note, s.note ?? "");
    this.note.hidden = !s.note;
    const may = canControl(this.me);
    const admin = this.me.role === "admin";
    this.request.hidden = !may || mine || s.pending === this.me.username;
    setText(this.request, s.holder === null ? "Take control" : "Request control");
    this.release.hidden = !(mine || (admin && s.holder !== null) || s.pending === this.me.username);
    setText(this.release, mine || admin ? "Release" : "Withdraw request");
    this.handover.hidden = !((mine || admin) && s.pending !== null);
    setText(this.handover, s.pending === null ? "Hand over" : `Hand over to ${s.pending}`);
  }
}
