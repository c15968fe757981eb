// Who is signed in (GET /api/me), signing out, and the navigation bar every page shows.

import type { Me } from "../generated/protocol";
import { HttpError, get, post } from "./http";

/** May run study sessions (start, mark, stop, add participants). */
export function canRunStudy(me: Me | null): boolean {
  return me === null || me.role === "admin" || me.role === "clinician";
}

/** May drive the arm (needs the control lease as well). */
export function canControl(me: Me | null): boolean {
  return me === null || me.can_control;
}

/**
 * The signed-in user. ``null`` when the server has no access control (a console
 * started without auth answers 404); a 401 sends the browser to the login page.
 */
export async function getMe(): Promise<Me | null> {
  try {
    return await get<Me>("/api/me");
  } catch (e) {
    if (e instanceof HttpError && e.status === 404) return null;
    throw e;
  }
}

export async function logout(): Promise<void> {
  try {
    await post<unknown>("/api/logout", {}, { redirectOn401: false });
  } catch (e) {
    // Already signed out is fine; anything else is worth seeing.
    if (!(e instanceof HttpError && e.status === 401)) throw e;
  }
}

export type Page = "console" | "dashboard" | "participant";

const LINKS: { page: Page; href: string; label: string }[] = [
  { page: "console", href: "./", label: "Console" },
  { page: "dashboard", href: "dashboard.html", label: "Dashboard" },
  { page: "participant", href: "participant.html", label: "Participant screen" },
];

/**
 * Fill ``el`` with links to the pages, the user and role, and a logout button.
 * ``el`` keeps its own data-testid; the parts get ``nav-<page>``, ``nav-user``,
 * ``nav-role`` and ``nav-logout``.
 */
export function renderNav(el: HTMLElement, current: Page, me: Me | null): void {
  el.classList.add("nav");
  const links = LINKS.map((l) => {
    const a = document.createElement("a");
    a.href = l.href;
    a.textContent = l.label;
    a.dataset["testid"] = `nav-${l.page}`;
    if (l.page === current) a.setAttribute("aria-current", "page");
    return a;
  });
  const parts: HTMLElement[] = [...links];
  if (me !== null) {
    const user = document.createElement("span");
    user.className = "nav-user";
    user.dataset["testid"] = "nav-user";
    user.textContent = me.username;
    const role = document.createElement("span");
    role.className = "nav-role";
    role.dataset["testid"] = "nav-role";
    role.dataset["role"] = me.role;
    role.textContent = me.role;
    const out = document.createElement("button");
    out.type = "button";
    out.dataset["testid"] = "nav-logout";
    out.textContent = "Log out";
    out.addEventListener("click", () => {
      out.disabled = true;
      logout()
        .then(() => window.location.assign("login.html"))
        .catch(() => {
          out.disabled = false;
        });
    });
    parts.push(user, role, out);
  }
  el.replaceChildren(...parts);
}
