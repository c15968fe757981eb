// Clinician dashboard: participants, schedules and progress, the running session
// (instruction, timer, split marks, counting errors), results (Table III) and
// session detail with its recorded traces.

import "../style.css";
import "../common/pages.css";
import { byTestId, setData, setText } from "../dom";
import { canRunStudy, getMe, renderNav } from "../common/auth";
import { button, el, typing } from "../common/el";
import { ACTIONS_PER_SESSION, SESSIONS_PER_MODE, api, clock, instructionText, progress } from "../common/study";
import type {
  Event as SessionEvent,
  Me,
  Mode,
  ParticipantDetail,
  Results,
  SessionDetail,
  SessionSummary,
} from "../generated/protocol";
import { DetailTrace, traceData } from "./detail";
import { RecordingReview } from "./review";
import { renderBars } from "./plot";
import type { BarGroup } from "./plot";

const POLL_MS = 1000;

function markTimes(s: SessionDetail): number[] {
  return s.splits.map((x) => x.t);
}

/** Parse a server timestamp; one without a zone is UTC. */
function wallMs(iso: string): number {
  return Date.parse(/(Z|[+-]\d\d:?\d\d)$/.test(iso) ? iso : `${iso}Z`);
}

/**
 * Session time now. The server's clock for a session is the time of its events (a
 * resumed session continues from its last one), so count on from the newest event.
 */
function elapsed(s: SessionDetail): number | null {
  // The task ends with the sixth mark: that is the session's time, whenever Stop comes.
  const sixth = s.splits[ACTIONS_PER_SESSION - 1];
  if (sixth !== undefined) return sixth.t;
  if (s.status !== "running") return s.duration_s ?? s.stop_s;
  let last: SessionEvent | null = null;
  for (const e of s.events) if (last === null || e.t >= last.t) last = e;
  if (last !== null) return Math.max(0, last.t + (Date.now() - wallMs(last.wall)) / 1000);
  return s.started_at === null ? null : Math.max(0, (Date.now() - wallMs(s.started_at)) / 1000);
}

/** How long a two-step action (stop early, redo a completed session) stays armed. */
const CONFIRM_MS = 5000;

function sessionTime(s: SessionSummary): string {
  if (s.duration_s !== null) return `${s.duration_s.toFixed(1)} s`;
  return s.status === "incomplete" ? "–" : "";
}

function splitItems(times: readonly number[], testid: string): HTMLElement[] {
  return times.map((t, i) =>
    el("li", { testid: `${testid}-${i}` }, `action ${i + 1}: `, el("b", { text: clock(t) }), ` (+${(t - (times[i - 1] ?? 0)).toFixed(1)} s)`),
  );
}

class Dashboard {
  private me: Me | null = null;
  private participants: ParticipantDetail[] = [];
  private selected: ParticipantDetail | null = null;
  private running: SessionDetail | null = null;
  private busy = false;
  private detailSeq = 0;
  /** Stop pressed with fewer than six marks: a second press within CONFIRM_MS stops. */
  private stopArmedUntil = 0;
  /** Session id whose redo was asked for once (a second click confirms). */
  private redoArmed: { id: number; until: number } | null = null;
  private errorsKey = "";
  private readonly status = byTestId("dash-status");
  private readonly trace = new DetailTrace(byTestId("detail-trace"));
  private readonly review = new RecordingReview();

  async init(): Promise<void> {
    this.me = await getMe();
    renderNav(byTestId("nav"), "dashboard", this.me);
    const allowed = canRunStudy(this.me);
    document.body.dataset["canRun"] = String(allowed);
    for (const id of ["add-participant-submit", "edit-participant-save", "start-next", "btn-mark", "btn-startstop", "btn-counting-error", "btn-undo"]) {
      byTestId<HTMLButtonElement>(id).disabled = !allowed;
    }
    this.wire();
    await Promise.all([this.loadParticipants(), this.loadResults()]);
    const q = new URLSearchParams(window.location.search);
    const p = Number(q.get("participant"));
    if (p > 0) await this.select(p);
    else if (this.participants.length === 1 && this.participants[0] !== undefined) await this.select(this.participants[0].id);
    const s = Number(q.get("session"));
    if (s > 0) await this.showDetail(s);
    window.setInterval(() => void this.poll(), POLL_MS);
    window.setInterval(() => this.tickTimer(), 100);
  }

  private say(msg: string, error = false): void {
    setText(this.status, msg);
    this.status.classList.toggle("error", error);
  }

  /** Run one user action, one at a time, reporting its failure in the status line. */
  private act(what: string, f: () => Promise<void>): void {
    if (this.busy) return;
    this.busy = true;
    const before = this.status.textContent;
    f()
      .then(() => {
        if (this.status.textContent === before) this.say("");
      })
      .catch((e: unknown) => this.say(`${what}: ${e instanceof Error ? e.message : String(e)}`, true))
      .finally(() => {
        this.busy = false;
      });
  }

  private wire(): void {
    const form = byTestId<HTMLFormElement>("add-participant-form");
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      const code = byTestId<HTMLInputElement>("add-participant-code");
      const notes = byTestId<HTMLInputElement>("add-participant-notes");
      if (code.value.trim() === "") {
        this.say("Enter a participant code.", true);
        return;
      }
      this.act("add participant", async () => {
        const p = await api.addParticipant(code.value.trim(), notes.value.trim());
        code.value = "";
        notes.value = "";
        await this.loadParticipants();
        await this.select(p.id);
      });
    });
    const edit = byTestId<HTMLFormElement>("edit-participant-form");
    edit.addEventListener("submit", (ev) => {
      ev.preventDefault();
      const p = this.selected;
      if (p === null) return;
      const code = byTestId<HTMLInputElement>("edit-participant-code").value.trim();
      const notes = byTestId<HTMLInputElement>("edit-participant-notes").value.trim();
      if (code === "") {
        this.say("A participant needs a code.", true);
        return;
      }
      this.act("edit participant", async () => {
        await api.editParticipant(p.id, { code, notes });
        await this.loadParticipants();
        await this.select(p.id);
        this.say(`Saved ${code}.`);
      });
    });
    byTestId("btn-undo").addEventListener("click", (ev) => {
      (ev.currentTarget as HTMLElement).blur();
      this.undo();
    });
    byTestId("start-next").addEventListener("click", (ev) => {
      (ev.currentTarget as HTMLElement).blur();
      this.startNext();
    });
    byTestId("btn-mark").addEventListener("click", (ev) => {
      (ev.currentTarget as HTMLElement).blur();
      this.mark();
    });
    byTestId("btn-startstop").addEventListener("click", (ev) => {
      (ev.currentTarget as HTMLElement).blur();
      this.startStop();
    });
    byTestId("btn-counting-error").addEventListener("click", (ev) => {
      (ev.currentTarget as HTMLElement).blur();
      this.countingError();
    });
    // Enter = mark, S = start/stop, C = counting error. The console's keys (space,
    // arrows, digits) are left alone; nothing fires while a field has focus.
    window.addEventListener("keydown", (ev) => {
      if (ev.repeat || ev.ctrlKey || ev.metaKey || ev.altKey || typing(ev.target)) return;
      if (!canRunStudy(this.me)) return;
      if (ev.key === "Enter") {
        ev.preventDefault();
        this.mark();
      } else if (ev.key === "s" || ev.key === "S") {
        ev.preventDefault();
        this.startStop();
      } else if (ev.key === "c" || ev.key === "C") {
        ev.preventDefault();
        this.countingError();
      } else if (ev.key === "u" || ev.key === "U") {
        ev.preventDefault();
        this.undo();
      }
    });
  }

  private startNext(): void {
    const p = this.selected;
    if (p === null) {
      this.say("Pick a participant first.", true);
      return;
    }
    this.act("start session", async () => {
      const s = await api.startSession(p.id);
      this.running = s;
      await this.select(p.id);
    });
  }

  private startStop(): void {
    if (this.running !== null && this.running.status === "running") {
      const id = this.running.id;
      const marks = this.running.marks;
      const btn = byTestId("btn-startstop");
      if (marks < ACTIONS_PER_SESSION && Date.now() > this.stopArmedUntil) {
        // Stopping early makes the session incomplete: ask once more.
        this.stopArmedUntil = Date.now() + CONFIRM_MS;
        setData(btn, "confirm", "true");
        this.say(
          `Only ${marks} of ${ACTIONS_PER_SESSION} actions are marked: stopping now leaves the session incomplete ` +
            `(it does not count; redo it). Press Stop (S) again to stop.`,
          true,
        );
        window.setTimeout(() => {
          if (Date.now() >= this.stopArmedUntil) setData(btn, "confirm", "false");
        }, CONFIRM_MS + 50);
        return;
      }
      this.stopArmedUntil = 0;
      setData(btn, "confirm", "false");
      this.act("stop session", async () => {
        this.running = await api.stop(id);
        await this.afterSessionChange();
      });
    } else {
      this.startNext();
    }
  }

  private mark(): void {
    const s = this.running;
    if (s === null || s.status !== "running") return;
    if (s.marks >= ACTIONS_PER_SESSION) {
      this.say("All six actions are marked: stop the session (S).", true);
      return;
    }
    this.act("mark", async () => {
      this.running = await api.mark(s.id);
      if (this.running.status !== "running") await this.afterSessionChange();
      else this.renderRun();
    });
  }

  private undo(): void {
    const s = this.running;
    if (s === null || s.status !== "running" || !s.can_undo) return;
    this.act("undo", async () => {
      this.running = await api.undo(s.id);
      this.renderRun();
    });
  }

  private countingError(): void {
    const s = this.running;
    if (s === null || s.status !== "running") return;
    this.act("counting error", async () => {
      this.running = await api.countingError(s.id);
      this.renderRun();
    });
  }

  private async afterSessionChange(): Promise<void> {
    if (this.selected !== null) await this.select(this.selected.id);
    await Promise.all([this.loadParticipants(), this.loadResults()]);
  }

  private async poll(): Promise<void> {
    if (this.busy) return;
    try {
      if (this.running !== null && this.running.status === "running") {
        const s = await api.session(this.running.id);
        if (this.busy) return;
        this.running = s;
        if (s.status !== "running") await this.afterSessionChange();
        else this.renderRun();
      } else {
        // A session started elsewhere (another clinician, the API): follow it.
        const cur = await api.current();
        if (this.busy || cur === null) return;
        this.running = await api.session(cur.id);
        await this.select(cur.participant_id);
      }
    } catch {
      // a transient failure: the next poll tries again
    }
  }

  private async loadParticipants(): Promise<void> {
    const list = await api.participants();
    // The list has no schedules; fetch them for the per-mode progress and state.
    this.participants = await Promise.all(list.map((p) => api.participant(p.id)));
    this.renderParticipants();
  }

  private renderParticipants(): void {
    const body = byTestId("participants-body");
    byTestId("participants-empty").hidden = this.participants.length > 0;
    body.replaceChildren(
      ...this.participants.map((p) => {
        const prog = progress(p.schedule);
        const state =
          prog.running !== null
            ? "running"
            : prog.interrupted.length > 0
              ? "interrupted"
              : prog.incomplete.length > 0
                ? "incomplete"
                : prog.next === null
                  ? "finished"
                  : "";
        const order = p.first_mode === "shared" ? "shared → manual" : "manual → shared";
        const tr = el(
          "tr",
          { testid: `participant-row-${p.id}`, cls: "clickable" },
          el("td", { testid: "participant-code", text: p.code }),
          el("td", { text: order }),
          el("td", { testid: "participant-progress", text: `${prog.done} / ${prog.total}` }),
          el("td", { text: `${prog.byMode.shared} / ${SESSIONS_PER_MODE}` }),
          el("td", { text: `${prog.byMode.manual} / ${SESSIONS_PER_MODE}` }),
          el("td", { testid: "participant-state", text: state }),
        );
        tr.dataset["code"] = p.code;
        tr.classList.toggle("selected", this.selected?.id === p.id);
        // Not through act(): a click while another action is finishing (Redo reloading the
        // list) must not be dropped; select() itself keeps only the newest choice.
        tr.addEventListener("click", () => {
          this.select(p.id).catch((e: unknown) =>
            this.say(`open participant: ${e instanceof Error ? e.message : String(e)}`, true),
          );
        });
        return tr;
      }),
    );
  }

  /** Bumped by every select(): an answer to an older one (a refresh started before the
   * user clicked another participant) is dropped instead of overwriting the newer choice. */
  private selectSeq = 0;

  private async select(id: number): Promise<void> {
    const seq = ++this.selectSeq;
    const p = await api.participant(id);
    if (seq !== this.selectSeq) return;
    this.selected = p;
    const i = this.participants.findIndex((x) => x.id === id);
    if (i >= 0) this.participants[i] = p;
    const url = new URL(window.location.href);
    url.searchParams.set("participant", String(id));
    window.history.replaceState(null, "", url);
    const prog = progress(p.schedule);
    if (prog.running !== null) {
      const running = this.running?.id === prog.running.id && this.running.status === "running" ? this.running : await api.session(prog.running.id);
      if (seq !== this.selectSeq) return;
      this.running = running;
    } else if (this.running !== null && this.running.participant_id === id && this.running.status === "running") {
      this.running = null;
    }
    this.renderParticipants();
    this.renderSchedule();
    this.renderRun();
  }

  private renderSchedule(): void {
    const p = this.selected;
    const panel = byTestId("schedule");
    panel.hidden = p === null;
    if (p === null) return;
    const sessions = p.schedule;
    const prog = progress(sessions);
    setText(byTestId("schedule-title"), `${p.code} · ${p.first_mode} first`);
    const codeIn = byTestId<HTMLInputElement>("edit-participant-code");
    const notesIn = byTestId<HTMLInputElement>("edit-participant-notes");
    const form = byTestId("edit-participant-form");
    if (form.dataset["participant"] !== String(p.id) || !form.contains(document.activeElement)) {
      codeIn.value = p.code;
      notesIn.value = p.notes;
      form.dataset["participant"] = String(p.id);
    }
    setText(
      byTestId("schedule-progress"),
      `${prog.done} of ${prog.total} done (shared ${prog.byMode.shared}/12, manual ${prog.byMode.manual}/12)` +
        (prog.next === null ? " · schedule complete" : ` · next: #${prog.next.ordinal + 1} ${prog.next.mode}`),
    );
    const start = byTestId<HTMLButtonElement>("start-next");
    start.disabled = !canRunStudy(this.me) || prog.next === null || prog.running !== null;
    const allowed = canRunStudy(this.me);
    const rows = [...sessions].sort((a, b) => a.ordinal - b.ordinal || a.attempt - b.attempt);
    byTestId("schedule-body").replaceChildren(
      ...rows.map((s) => {
        const actions = el("td", { cls: "row-actions" });
        if (s.status === "interrupted" && allowed) {
          actions.append(
            button(`resume-${s.id}`, "Resume", () =>
              this.act("resume", async () => {
                this.running = await api.resume(s.id);
                await this.afterSessionChange();
              }),
            ),
          );
        }
        if ((s.status === "interrupted" || s.status === "incomplete" || s.status === "completed") && allowed) {
          actions.append(this.redoButton(s));
        }
        if (s.status !== "scheduled") {
          // Not through act(): reading a session changes nothing, and a click made while
          // another action finishes (Stop reloading the schedule) must not be dropped.
          actions.append(
            button(`detail-${s.id}`, "Detail", () => {
              this.showDetail(s.id).catch((e: unknown) =>
                this.say(`session detail: ${e instanceof Error ? e.message : String(e)}`, true),
              );
            }),
          );
        }
        const tr = el(
          "tr",
          { testid: `session-row-${s.ordinal}${s.attempt > 0 ? `-${s.attempt}` : ""}` },
          el("td", { text: String(s.ordinal + 1) }),
          el("td", { cls: `mode-${s.mode}`, text: s.mode }),
          el("td", { text: String(s.set_index + 1) }),
          el("td", { testid: "session-layout", text: s.near_row.join(" · ") }),
          el("td", { text: String(s.start_number) }),
          el("td", { testid: "session-status", cls: `st-${s.status}`, text: s.status }),
          el("td", {
            testid: "session-time",
            text: sessionTime(s),
            ...(s.stop_s === null ? {} : { title: `Stop pressed at ${s.stop_s.toFixed(1)} s` }),
          }),
          el("td", { text: s.status === "scheduled" ? "" : String(s.counting_errors) }),
          actions,
        );
        tr.dataset["status"] = s.status;
        tr.dataset["sessionId"] = String(s.id);
        return tr;
      }),
    );
  }

  /** Redo: interrupted and incomplete sessions at once; a completed one (its time
   *  would leave the results) only after a second click. */
  private redoButton(s: SessionSummary): HTMLButtonElement {
    const armed = this.redoArmed !== null && this.redoArmed.id === s.id && Date.now() < this.redoArmed.until;
    const b = button(`redo-${s.id}`, armed ? "Confirm redo" : "Redo", () => {
      if (s.status === "completed" && !(this.redoArmed?.id === s.id && Date.now() < this.redoArmed.until)) {
        this.redoArmed = { id: s.id, until: Date.now() + CONFIRM_MS };
        b.textContent = "Confirm redo";
        setData(b, "confirm", "true");
        this.say(`Redo #${s.ordinal + 1}? Its ${sessionTime(s)} leaves the results; click "Confirm redo".`, true);
        return;
      }
      this.redoArmed = null;
      this.act("redo", async () => {
        const fresh = await api.redo(s.id);
        await this.afterSessionChange();
        this.say(`#${s.ordinal + 1} is scheduled again (attempt ${fresh.attempt + 1}).`);
      });
    });
    if (armed) setData(b, "confirm", "true");
    return b;
  }

  /** Counting errors with an editable note each (saved on change). */
  private errorItems(s: SessionDetail, testid: string): HTMLElement[] {
    const allowed = canRunStudy(this.me);
    return s.counting_error_list.map((e, i) => {
      const input = el("input", { testid: `${testid}-note-${i}` });
      input.value = e.note;
      input.placeholder = "note, e.g. said 85 after 87";
      input.maxLength = 500;
      input.disabled = !allowed;
      input.addEventListener("keydown", (ev) => {
        if (ev.key === "Enter") input.blur();
      });
      input.addEventListener("change", () => {
        const note = input.value.trim();
        this.act("counting-error note", async () => {
          const got = await api.setNote(s.id, e.seq, note);
          if (this.running?.id === got.id) this.running = got;
          setData(input, "saved", "true");
          this.say("Note saved.");
        });
      });
      return el("li", { testid: `${testid}-${i}` }, `counting error at ${clock(e.t)} `, input);
    });
  }

  private renderRun(): void {
    const s = this.running;
    const panel = byTestId("run-panel");
    panel.hidden = s === null;
    if (s === null) return;
    // Keep the schedule row of the running session (marks, errors) in step.
    const row = this.selected?.schedule.findIndex((x) => x.id === s.id) ?? -1;
    const old = row >= 0 ? this.selected?.schedule[row] : undefined;
    if (this.selected !== null && old !== undefined && (old.counting_errors !== s.counting_errors || old.status !== s.status)) {
      this.selected.schedule[row] = { ...old, status: s.status, marks: s.marks, counting_errors: s.counting_errors, duration_s: s.duration_s };
      this.renderSchedule();
    }
    panel.dataset["sessionId"] = String(s.id);
    setData(panel, "status", s.status);
    setText(byTestId("run-title"), `${s.participant_code} · #${s.ordinal + 1} · ${s.mode} control · ${s.status}`);
    const insEl = byTestId("run-instruction");
    setData(insEl, "action", String(s.marks));
    setText(insEl, instructionText(s));
    setText(byTestId("run-action"), s.status === "running" ? `${Math.min(s.marks + 1, ACTIONS_PER_SESSION)} of ${ACTIONS_PER_SESSION}` : "–");
    setText(byTestId("run-start-number"), String(s.start_number));
    setText(byTestId("run-counting-errors"), String(s.counting_errors));
    byTestId<HTMLButtonElement>("btn-undo").disabled = !canRunStudy(this.me) || !s.can_undo;
    setText(
      byTestId("run-timer-note"),
      s.splits.length >= ACTIONS_PER_SESSION ? "· at the sixth mark" : "",
    );
    const errKey = `${s.id}:${s.counting_error_list.map((e) => e.seq).join(",")}`;
    const errs = byTestId("run-errors");
    if (errKey !== this.errorsKey && !errs.contains(document.activeElement)) {
      this.errorsKey = errKey;
      errs.replaceChildren(...this.errorItems(s, "run-error"));
    }
    const marks = byTestId<HTMLButtonElement>("btn-mark");
    marks.disabled = !canRunStudy(this.me) || s.status !== "running" || s.marks >= ACTIONS_PER_SESSION;
    byTestId<HTMLButtonElement>("btn-counting-error").disabled = !canRunStudy(this.me) || s.status !== "running";
    const ss = byTestId<HTMLButtonElement>("btn-startstop");
    ss.firstChild!.textContent = s.status === "running" ? "Stop " : "Start next ";
    ss.dataset["action"] = s.status === "running" ? "stop" : "start";
    byTestId("run-splits").replaceChildren(...splitItems(markTimes(s), "run-split"));
    this.tickTimer();
  }

  private tickTimer(): void {
    const s = this.running;
    if (s === null) return;
    setText(byTestId("run-timer"), clock(elapsed(s) ?? 0));
  }

  private async showDetail(id: number): Promise<void> {
    // Only the newest request is shown: an older answer that arrives later is dropped.
    const seq = ++this.detailSeq;
    const s = await api.session(id);
    if (seq !== this.detailSeq) return;
    const panel = byTestId("detail");
    panel.hidden = false;
    panel.dataset["sessionId"] = String(id);
    setText(byTestId("detail-title"), `${s.participant_code} · #${s.ordinal + 1} · ${s.mode} control`);
    const facts: [string, string][] = [
      ["status", s.status],
      ["attempt", String(s.attempt + 1)],
      ["start number", String(s.start_number)],
      ["time", s.duration_s === null ? "–" : `${s.duration_s.toFixed(2)} s`],
      ["stopped at", s.stop_s === null ? "–" : `${s.stop_s.toFixed(2)} s`],
      ["marks", `${s.marks} / ${ACTIONS_PER_SESSION}`],
      ["counting errors", String(s.counting_errors)],
      ["events", String(s.events.length)],
    ];
    byTestId("detail-facts").replaceChildren(
      ...facts.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { testid: `detail-fact-${k.replace(/ /g, "-")}`, text: v })]),
    );
    const d = traceData(s.events);
    this.trace.show(d);
    byTestId("detail-no-trace").hidden = d.t.length > 0;
    // The live marks (an undone mark is not drawn as one).
    byTestId("detail-marks").replaceChildren(...splitItems(markTimes(s), "detail-mark"));
    byTestId("detail-errors").replaceChildren(...this.errorItems(s, "detail-error"));
    void this.review.show(s);
    const url = new URL(window.location.href);
    url.searchParams.set("session", String(id));
    window.history.replaceState(null, "", url);
    panel.scrollIntoView({ block: "nearest" });
  }

  private async loadResults(): Promise<void> {
    this.renderResults(await api.results());
  }

  private renderResults(r: Results): void {
    const cell = (row: { mean_s: number | null; sd_s: number | null; n: number; n_used: number }): HTMLElement => {
      const td = el("td", {
        text: row.mean_s === null ? "–" : `${row.mean_s.toFixed(2)} (${row.sd_s === null ? "–" : row.sd_s.toFixed(2)})`,
        title: `${row.n} completed sessions, ${row.n_used} used after dropping the fastest and slowest`,
      });
      td.dataset["n"] = String(row.n);
      return td;
    };
    const pct = (v: number | null): string => (v === null ? "–" : `${v.toFixed(1)} %`);
    const rows = r.participants.map((p) => {
      const shared = cell(p.shared);
      shared.dataset["testid"] = "results-shared";
      const manual = cell(p.manual);
      manual.dataset["testid"] = "results-manual";
      const tr = el(
        "tr",
        { testid: `results-row-${p.participant_code}` },
        el("td", { text: p.participant_code }),
        shared,
        manual,
        el("td", { testid: "results-improvement", text: pct(p.improvement_pct) }),
      );
      return tr;
    });
    rows.push(
      el(
        "tr",
        { testid: "results-overall", cls: "total" },
        el("td", { text: "All participants" }),
        el("td"),
        el("td"),
        el("td", { testid: "results-overall-improvement", text: pct(r.overall_improvement_pct) }),
      ),
    );
    byTestId("results-body").replaceChildren(...rows);
    byTestId("results-table").dataset["rows"] = String(r.participants.length);
    const groups: BarGroup[] = r.participants.map((p) => ({
      label: p.participant_code,
      values: {
        shared: { mean: p.shared.mean_s, sd: p.shared.sd_s },
        manual: { mean: p.manual.mean_s, sd: p.manual.sd_s },
      } satisfies Record<Mode, { mean: number | null; sd: number | null }>,
    }));
    renderBars(byTestId("results-plot"), groups);
  }
}

new Dashboard().init().catch((e: unknown) => {
  const s = byTestId("dash-status");
  s.textContent = `dashboard failed to load: ${e instanceof Error ? e.message : String(e)}`;
  s.classList.add("error");
});
