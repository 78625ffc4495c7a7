// Signing in: the sign-in page (paste a token, or arrive with the `#token=` URL `discern serve` prints),
// asking /me who the token belongs to, and the header's name, role and sign-out button.

import { api } from './api.js';
import { h, setChildren } from './dom.js';
import { getMe, getToken, setMe, setToken, signOut } from './session.js';

let pendingMessage = null; // why the user landed on the sign-in page (the server's 401 message)
let returnTo = null; // the page they wanted

export function setSignInReason(message) {
  pendingMessage = message;
}

export function rememberReturn(hash) {
  if (hash && !hash.startsWith('#/signin')) returnTo = hash;
}

/** Ask the server whose token this is; false (and the sign-in page, via signOut) when it refuses. */
export async function loadMe() {
  if (!getToken()) return false;
  try {
    setMe(await api('/me'));
    return true;
  } catch (err) {
    // A 401 has signed out already. Anything else (the server is down) keeps the token, to try again.
    if (err.status !== 401) pendingMessage = `Could not check your token: ${err.message}`;
    return false;
  }
}

export function renderUser(container) {
  const me = getMe();
  document.body.classList.toggle('signed-out', !me); // no page links until someone is signed in
  if (!me) {
    container.replaceChildren();
    return;
  }
  setChildren(container,
    h('span', { class: 'user-name', 'data-testid': 'user-name' }, me.name),
    h('span', { class: `role role-${me.role}`, title: me.role === 'admin' ? 'may do everything' : 'may read and label' }, me.role),
    h('button', { type: 'button', class: 'quiet', onclick: () => signOut(null) }, 'Sign out'));
}

function finishSignIn() {
  const target = returnTo || '#/datasets';
  returnTo = null;
  pendingMessage = null;
  window.dispatchEvent(new CustomEvent('signedin'));
  window.location.hash = target;
}

export function signInView(outlet) {
  // Kept until a sign-in succeeds: the page may be drawn twice on the way here (hash change, then router).
  const message = pendingMessage;
  const input = h('input', {
    id: 'token', name: 'token', type: 'password', autocomplete: 'off', spellcheck: 'false', required: true,
    placeholder: 'dsc_…', 'aria-describedby': 'token-help',
  });
  const error = h('p', { class: 'error-text', role: 'alert', id: 'signin-error' }, message || '');
  const button = h('button', { type: 'submit', class: 'primary' }, 'Sign in');
  const retry = getToken()
    ? h('button', {
      type: 'button',
      onclick: async () => {
        retry.disabled = true;
        if (await loadMe()) finishSignIn();
        else {
          retry.disabled = false;
          error.textContent = pendingMessage || 'The saved token was not accepted.';
        }
      },
    }, 'Try the saved token again')
    : null;
  const form = h('form', {
    class: 'card signin',
    'aria-labelledby': 'signin-title',
    onsubmit: async (event) => {
      event.preventDefault();
      const value = input.value.trim();
      if (!value) return;
      button.disabled = true;
      error.textContent = '';
      setToken(value);
      if (await loadMe()) {
        finishSignIn();
      } else {
        button.disabled = false;
        error.textContent = pendingMessage || 'That token was not accepted.';
      }
    },
  },
  h('h1', { id: 'signin-title' }, 'Sign in to Discern'),
  h('label', { for: 'token' }, 'Access token'),
  input,
  h('p', { id: 'token-help', class: 'muted' },
    'Open the sign-in address that ', h('code', {}, 'discern serve'), ' printed at its first start, or paste a token from ',
    h('code', {}, 'discern token create --name NAME --role labeler'), '.'),
  error,
  h('div', { class: 'actions' }, retry, button));
  outlet.append(h('section', { class: 'signin-page' }, form));
  input.focus();
}
