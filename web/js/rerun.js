// "Open in Rerun": the Rerun web viewer is served by Discern at /rerun/, and opens a recording (.rrd) from a
// URL. The viewer fetches that URL itself, so it carries the token as `access_token`. Each succeeded ranking
// gets a recording of the whole ranking by itself; a recording of one demo (rendered frames where the
// simulator can) is made on request with POST /recordings.

import { api, probe, withToken } from './api.js';
import { h, setChildren } from './dom.js';
import { watchJob } from './events.js';
import { progressView } from './jobs.js';
import { showError } from './toast.js';

const PROBE_MS = 3000;
const PROBE_TRIES = 60; // about three minutes of "being made", then a button to look again

export function viewerUrl(rrdPath) {
  const absolute = new URL(withToken(rrdPath), window.location.origin).href;
  return `/rerun/?url=${encodeURIComponent(absolute)}`;
}

function viewerLink(rrdPath, text, label) {
  return h('a', {
    class: 'button', href: viewerUrl(rrdPath), target: '_blank', rel: 'noopener', 'aria-label': label || text,
  }, text, ' ↗');
}

/** A route that does not exist at all (an older server) is no reason to keep asking. */
function routeMissing(message) {
  return message.startsWith('no such resource');
}

/** The whole ranking's recording: a link once it exists, else what the server says and a retry. */
export function rankingRecording(jobId) {
  const path = `/api/v1/jobs/${jobId}/recording.rrd`;
  const box = h('div', { class: 'rerun-box', 'data-testid': 'rerun-ranking' });
  let timer = null;
  let stopped = false;
  let tries = 0;

  async function check() {
    timer = null;
    const found = await probe(`/jobs/${jobId}/recording.rrd`);
    if (stopped) return;
    if (found.ok) {
      setChildren(box, viewerLink(path, 'Open ranking in Rerun'));
      return;
    }
    tries += 1;
    // 404: not made yet (it is queued once the ranking succeeds); 409: queued or running. Both come by
    // themselves; other answers (a failed recording, a missing route) need a person.
    const pending = (found.status === 404 && !routeMissing(found.message))
      || (found.status === 409 && !/failed|cancelled/.test(found.message));
    const waiting = pending && tries < PROBE_TRIES;
    setChildren(box,
      h('button', { type: 'button', disabled: true }, 'Open ranking in Rerun'),
      h('span', { class: 'muted small', role: 'status' }, ` ${found.message}`),
      waiting ? null : h('button', { type: 'button', class: 'quiet', onclick: () => { tries = 0; check(); } }, 'Look again'));
    if (waiting) timer = setTimeout(check, PROBE_MS);
  }

  check();
  return {
    element: box,
    stop: () => {
      stopped = true;
      if (timer) clearTimeout(timer);
    },
  };
}

/** One demo's recording: a link if it was made before, else a button that makes it and follows the job. */
export function demoRecording(jobId, demo) {
  const rrd = `/jobs/${jobId}/demos/${encodeURIComponent(demo)}/recording.rrd`;
  const box = h('div', { class: 'rerun-box', 'data-testid': 'rerun-demo' });
  let stopWatching = null;

  const make = async () => {
    setChildren(box, h('span', { class: 'muted', role: 'status' }, `Asking for a recording of ${demo}…`));
    let recording;
    try {
      recording = await api('/recordings', { method: 'POST', body: { job_id: jobId, demos: [demo], render: null } });
    } catch (err) {
      showError(err, `Could not record ${demo}`);
      offer(err.message);
      return;
    }
    const progress = h('div', {}, progressView(recording));
    setChildren(box, h('span', {}, `Recording ${demo} (job ${recording.id})`), progress);
    stopWatching = watchJob(recording.id, {
      onState: (state) => setChildren(progress, progressView({ ...recording, ...state })),
      onEnd: async (state) => {
        if (state.status !== 'succeeded') {
          offer(state.error || `the recording job ${state.status}`);
          return;
        }
        let done = recording;
        try {
          done = await api(`/recordings/${recording.id}`);
        } catch (err) {
          showError(err);
        }
        setChildren(box, viewerLink(done.rrd_url || `/api/v1${rrd}`, `Open ${demo} in Rerun`));
      },
      onError: (err) => showError(err, `Following the recording of ${demo}`),
    });
  };

  // Any role may ask for a recording: it only shows what the ranking already holds.
  const offer = (reason) => setChildren(box,
    h('button', { type: 'button', onclick: make }, `Record ${demo} for Rerun`),
    reason ? h('span', { class: 'muted small' }, ` ${reason}`) : null);

  probe(rrd).then((found) => {
    if (found.ok) setChildren(box, viewerLink(`/api/v1${rrd}`, `Open ${demo} in Rerun`));
    else offer(null);
  });
  return { element: box, stop: () => stopWatching?.() };
}
