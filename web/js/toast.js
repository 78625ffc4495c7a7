// Messages to the user. Errors stay until dismissed (they carry the server's explanation, which people need
// time to read); confirmations fade after a few seconds.

import { h } from './dom.js';

const INFO_SECONDS = 6;

function region() {
  let el = document.getElementById('toasts');
  if (!el) {
    el = h('div', { id: 'toasts', class: 'toasts' });
    document.body.append(el);
  }
  return el;
}

export function notify(message, kind = 'info') {
  const isError = kind === 'error';
  const toast = h(
    'div',
    { class: `toast toast-${kind}`, role: isError ? 'alert' : 'status' },
    h('span', { class: 'toast-text' }, message),
    h('button', { class: 'icon-button', type: 'button', 'aria-label': 'Dismiss', onclick: () => toast.remove() }, '×'),
  );
  region().append(toast);
  if (!isError) setTimeout(() => toast.remove(), INFO_SECONDS * 1000);
  return toast;
}

/** Show an error (an ApiError's message is the server's detail). */
export function showError(err, context = '') {
  if (err?.name === 'AbortError') return null;
  const text = err?.message || String(err);
  return notify(context ? `${context}: ${text}` : text, 'error');
}

export function clearToasts() {
  region().replaceChildren();
}
