// The keyboard-shortcut overlay (`?`) and the emergency-stop key (Esc).

import { byTestId } from "./dom";

function editing(el: EventTarget | null): boolean {
  if (!(el instanceof HTMLElement)) return false;
  return el.isContentEditable || el instanceof HTMLInputElement || el instanceof HTMLTextAreaElement || el instanceof HTMLSelectElement;
}

export interface ShortcutHooks {
  /** Esc outside a text field while the help is closed. */
  onEmergencyStop?: () => void;
}

/** Wire `?` (toggle the help dialog) and Esc (emergency stop; closes the help first). */
export function attachShortcuts(hooks: ShortcutHooks, win: Window = window): void {
  const help = byTestId<HTMLDialogElement>("help");
  const toggle = (): void => {
    if (help.open) help.close();
    else help.showModal();
  };
  byTestId("help-open").addEventListener("click", (ev) => {
    toggle();
    (ev.currentTarget as HTMLElement).blur();
  });
  win.addEventListener("keydown", (ev) => {
    if (ev.ctrlKey || ev.metaKey || ev.altKey || ev.repeat) return;
    if (ev.key === "?" && !editing(ev.target)) {
      ev.preventDefault();
      toggle();
    } else if (ev.key === "Escape") {
      if (help.open || editing(ev.target)) return; // the dialog closes / the field lets go
      ev.preventDefault();
      hooks.onEmergencyStop?.();
    }
  });
}
