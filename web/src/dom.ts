// Small DOM helpers: every element the code touches is found by its data-testid.

export function byTestId<T extends HTMLElement = HTMLElement>(id: string, root: ParentNode = document): T {
  const el = root.querySelector<T>(`[data-testid="${id}"]`);
  if (el === null) throw new Error(`element [data-testid="${id}"] missing from the page`);
  return el;
}

export function setText(el: HTMLElement, text: string): void {
  if (el.textContent !== text) el.textContent = text;
}

/** Text for an element the layout keeps to a fixed number of lines (it clips the rest):
 *  the whole text is also its tooltip. */
export function setLine(el: HTMLElement, text: string): void {
  setText(el, text);
  if (el.title !== text) el.title = text;
}

export function setData(el: HTMLElement, key: string, value: string): void {
  if (el.dataset[key] !== value) el.dataset[key] = value;
}

export function fmt(v: number | null, digits = 3): string {
  return v !== null && Number.isFinite(v) ? v.toFixed(digits) : "–";
}
