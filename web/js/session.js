// Who is signed in: the bearer token (kept in localStorage, so a reload stays signed in) and the /me answer.

const TOKEN_KEY = 'discern.token';

let token = localStorage.getItem(TOKEN_KEY);
let me = null; // {name, role} once /me answered
const signedOutListeners = [];

export function getToken() {
  return token;
}

export function setToken(value) {
  token = value;
  localStorage.setItem(TOKEN_KEY, value);
}

export function getMe() {
  return me;
}

export function setMe(value) {
  me = value;
}

export function isAdmin() {
  return me?.role === 'admin';
}

/** Forget the token; listeners show the sign-in page, with `message` saying why (e.g. the server's 401). */
export function signOut(message = null) {
  token = null;
  me = null;
  localStorage.removeItem(TOKEN_KEY);
  for (const listener of signedOutListeners) listener(message);
}

export function onSignedOut(listener) {
  signedOutListeners.push(listener);
}

/**
 * A `#token=...` in the address (the sign-in URL `discern serve` prints): store it and drop it from the
 * address bar and history, so the token is not left visible or bookmarked.
 */
export function takeTokenFromHash() {
  const match = /(?:^#|&)token=([^&]+)/.exec(window.location.hash);
  if (!match) return false;
  setToken(decodeURIComponent(match[1]));
  history.replaceState(null, '', `${window.location.pathname}${window.location.search}#/datasets`);
  return true;
}
