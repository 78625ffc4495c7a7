// Hash routing (#/datasets, #/datasets/3, #/jobs/7): the server serves index.html only at `/`, and hash
// changes never reach it. Each view renders into the main element and returns a cleanup function, which runs
// before the next view (closing event streams, removing keyboard handlers).

const routes = [];
let cleanup = null;
let outlet = null;
let fallback = '#/datasets';

/** route('#/datasets/:id', view): view(outlet, {id}, query) → cleanup | Promise<cleanup> | undefined. */
export function route(pattern, view) {
  const names = [];
  const source = pattern
    .replace(/^#/, '')
    .replace(/[.*+?^${}()|[\]\\]/g, '\\$&')
    .replace(/:(\w+)/g, (_, name) => {
      names.push(name);
      return '([^/]+)';
    });
  routes.push({ regex: new RegExp(`^${source}$`), names, view });
}

function parse(hash) {
  const [path, search = ''] = hash.replace(/^#/, '').split('?');
  return { path: path || '/', query: new URLSearchParams(search) };
}

let beforeRender = null;
let renders = 0; // counts renders, so a view that finishes loading after the next one started is cleaned up

async function render() {
  await beforeRender?.();
  if (cleanup) {
    try {
      cleanup();
    } catch (err) {
      console.error('cleanup failed', err);
    }
    cleanup = null;
  }
  const { path, query } = parse(window.location.hash);
  for (const { regex, names, view } of routes) {
    const match = regex.exec(path);
    if (!match) continue;
    const params = Object.fromEntries(names.map((name, i) => [name, decodeURIComponent(match[i + 1])]));
    outlet.replaceChildren();
    window.scrollTo(0, 0);
    const number = ++renders;
    const result = await view(outlet, params, query);
    // The user may have navigated on while the view was loading: clean that one up at once.
    if (number !== renders) result?.();
    else cleanup = result || null;
    return;
  }
  window.location.hash = fallback;
}

/** before(): awaited ahead of every render (app.js signs in with a `#token=` address there). */
export function startRouter(element, defaultHash, before = null) {
  outlet = element;
  fallback = defaultHash;
  beforeRender = before;
  window.addEventListener('hashchange', render);
  return render();
}

/** Change the hash without rendering again (e.g. to remember the selected demo). */
export function replaceHash(hash) {
  history.replaceState(null, '', hash);
}

export function navigate(hash) {
  if (window.location.hash === hash) render();
  else window.location.hash = hash;
}
