// Discern's browser UI: sign in, then pages chosen by the address's hash. No build step: plain ES modules.

import { loadMe, rememberReturn, renderUser, setSignInReason, signInView } from './js/auth.js';
import { datasetsView } from './js/datasets.js';
import { labelingView } from './js/labeling.js';
import { jobView } from './js/results.js';
import { route, startRouter } from './js/router.js';
import { getMe, onSignedOut, setMe, takeTokenFromHash } from './js/session.js';
import { initTheme } from './js/theme.js';
import { clearToasts } from './js/toast.js';
import { trainingView } from './js/training.js';

const main = document.getElementById('main');
const user = document.getElementById('user');

/** Pages other than sign-in need a signed-in user; without one, go to sign-in and come back afterwards. */
function signedIn(view) {
  return (outlet, params, query) => {
    if (!getMe()) {
      rememberReturn(window.location.hash);
      window.location.hash = '#/signin';
      return undefined;
    }
    return view(outlet, params, query);
  };
}

route('#/signin', (outlet) => {
  if (getMe()) {
    window.location.hash = '#/datasets';
    return undefined;
  }
  signInView(outlet);
  return undefined;
});
route('#/datasets', signedIn(datasetsView));
route('#/datasets/:id', signedIn(labelingView));
route('#/datasets/:id/demos/:demo', signedIn(labelingView));
route('#/datasets/:id/train', signedIn(trainingView));
route('#/jobs/:id', signedIn(jobView));
route('#/jobs/:id/demos/:demo', signedIn(jobView));

onSignedOut((message) => {
  renderUser(user);
  setSignInReason(message);
  clearToasts();
  if (window.location.hash !== '#/signin') {
    rememberReturn(window.location.hash);
    window.location.hash = '#/signin';
  } else {
    // Already on the sign-in page (a refused token): no hashchange comes, so show the message here.
    main.replaceChildren();
    signInView(main);
  }
});
window.addEventListener('signedin', () => renderUser(user));

/** A sign-in address (`#token=...`) works on first load and when pasted into an open tab alike. */
async function signInFromAddress() {
  if (!takeTokenFromHash()) return;
  setMe(null);
  await loadMe();
  renderUser(user);
}

async function boot() {
  initTheme(document.getElementById('theme-toggle'));
  await signInFromAddress();
  if (!getMe()) await loadMe();
  renderUser(user);
  await startRouter(main, '#/datasets', signInFromAddress);
}

boot();
