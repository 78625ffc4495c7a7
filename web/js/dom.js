// Small DOM helpers: the UI is built from plain elements, so one terse constructor keeps views readable.

/**
 * h('button', {class: 'primary', onclick: fn, 'aria-label': 'Close'}, 'text', childNode)
 * Attributes starting with "on" become listeners; `null`/`false` attributes and children are skipped;
 * `dataset` and `style` take objects.
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === null || value === undefined || value === false) continue;
    if (key.startsWith('on') && typeof value === 'function') {
      el.addEventListener(key.slice(2).toLowerCase(), value);
    } else if (key === 'dataset') {
      Object.assign(el.dataset, value);
    } else if (key === 'style' && typeof value === 'object') {
      Object.assign(el.style, value);
    } else if (key in el && typeof value !== 'string') {
      el[key] = value; // properties such as checked, value, disabled given as non-strings
    } else {
      el.setAttribute(key, value === true ? '' : String(value));
    }
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

/** Replace an element's children. */
export function setChildren(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

// ---------------------------------------------------------------- formatting

export function formatBytes(n) {
  if (n === null || n === undefined) return '—';
  const units = ['B', 'KB', 'MB', 'GB', 'TB'];
  let value = n;
  let unit = 0;
  while (value >= 1024 && unit < units.length - 1) {
    value /= 1024;
    unit += 1;
  }
  return `${value.toFixed(unit === 0 ? 0 : 1)} ${units[unit]}`;
}

export function formatDate(iso) {
  if (!iso) return '—';
  const date = new Date(iso);
  return Number.isNaN(date.getTime()) ? iso : date.toLocaleString();
}

/**
 * Four significant digits, since L2D's score is a share of good segments plus a small tie-breaking term
 * (demos with no good segment differ only in that term, e.g. 4.549e-5 against 4.546e-5).
 */
export function formatScore(x) {
  if (x === null || x === undefined || Number.isNaN(x)) return '—';
  if (x === 0) return '0';
  if (Math.abs(x) < 1e-3) return Number(x).toExponential(3);
  return String(Number(Number(x).toPrecision(4)));
}

export function percent(x) {
  return `${Math.round(x * 100)}%`;
}

/** "1 demo", "3 demos". */
export function plural(n, word, many = `${word}s`) {
  return `${n} ${n === 1 ? word : many}`;
}

/** A label chip: good, okay, bad, or "unlabeled". */
export function labelChip(label) {
  if (!label) return h('span', { class: 'chip chip-none' }, 'unlabeled');
  return h('span', { class: `chip chip-${label}` }, label);
}

/**
 * Scroll a table row into view inside its scrolling box only (Element.scrollIntoView would scroll the page
 * too), keeping it clear of the sticky header.
 */
export function scrollRowIntoView(row) {
  const box = row.closest('.scroll');
  if (!box) return;
  const head = box.querySelector('thead')?.getBoundingClientRect().height || 0;
  const r = row.getBoundingClientRect();
  const b = box.getBoundingClientRect();
  if (r.top < b.top + head) box.scrollTop -= b.top + head - r.top;
  else if (r.bottom > b.bottom) box.scrollTop += r.bottom - b.bottom;
}
