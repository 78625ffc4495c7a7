// The sample dataset, offered while there is no dataset: what it is, a button that asks a worker to make it
// (admins; a labeler is told whom to ask), and the job's progress until the new dataset is in the list.

import { api } from './api.js';
import { h, plural, setChildren } from './dom.js';
import { watchJob } from './events.js';
import { cancelJob, progressView } from './jobs.js';
import { isAdmin } from './session.js';
import { notify, showError } from './toast.js';

function whoToAsk(admins) {
  if (!admins.length) return 'Adding it needs the admin role: ask an admin of this server.';
  const names = admins.length === 1 ? admins[0] : `${admins.slice(0, -1).join(', ')} or ${admins.at(-1)}`;
  return `Adding it needs the admin role: ask ${names}.`;
}

/** The "Try a sample dataset" card; onAdded() runs once a sample job has stored its dataset. Returns
 * {element, stop}; stop() stops following the job (the job itself runs on). */
export function sampleCard(onAdded) {
  const text = h('p', {}, 'Loading what the sample is…');
  const actions = h('div', { class: 'row-actions' });
  const progress = h('div', { class: 'progress-box', 'data-testid': 'sample-progress' });
  const element = h('section', { class: 'card', 'aria-labelledby': 'sample-title', 'data-testid': 'sample-card' },
    h('h2', { id: 'sample-title' }, 'Try a sample dataset'), text, actions, progress);
  let admins = [];
  let stopWatch = null;
  let stopped = false;

  const add = h('button', { type: 'button', class: 'primary', onclick: () => start() }, 'Add the sample dataset');

  function idle() {
    stopWatch = null;
    add.disabled = false;
    setChildren(progress);
    setChildren(actions, isAdmin() ? add : h('p', { class: 'note' }, whoToAsk(admins)));
  }

  function finish(job) {
    stopWatch = null;
    if (stopped) return;
    if (job.status === 'succeeded') {
      const made = job.metrics || {};
      notify(made.created === false
        ? `The sample dataset was added before: ${made.dataset_name}.`
        : `Added the sample dataset ${made.dataset_name}: ${plural(made.demos, 'demo')}.`, 'success');
      idle();
      onAdded(made.dataset_id);
      return;
    }
    if (job.status === 'failed') showError(new Error(job.error || 'the job failed'), 'The sample dataset could not be made');
    else if (job.status === 'cancelled') notify(`The sample job ${job.id} was cancelled.`);
    idle();
  }

  function follow(job) {
    add.disabled = true;
    const cancel = h('button', {
      type: 'button', class: 'danger',
      onclick: async () => {
        cancel.disabled = true;
        if (!(await cancelJob(job))) cancel.disabled = false;
      },
    }, 'Cancel');
    setChildren(actions, isAdmin() ? [add, cancel] : h('p', { class: 'note' }, 'Someone is adding the sample dataset now.'));
    setChildren(progress, progressView(job));
    stopWatch = watchJob(job.id, {
      onState: (state) => {
        job = { ...job, ...state };
        if (!stopped) setChildren(progress, progressView(job));
      },
      onEnd: (state) => finish({ ...job, ...state }),
      onError: (err) => {
        showError(err, 'Lost the progress of the sample job');
        idle();
      },
    });
  }

  async function start() {
    add.disabled = true;
    try {
      follow(await api('/datasets/sample', { method: 'POST', body: {} }));
    } catch (err) {
      showError(err, 'Could not add the sample dataset');
      idle();
    }
  }

  (async () => {
    try {
      const sample = await api('/datasets/sample');
      if (stopped) return;
      admins = sample.admins;
      text.textContent = sample.description;
      if (sample.job) follow(sample.job);
      else idle();
    } catch (err) {
      text.textContent = `Could not read what the sample is: ${err.message}`;
      showError(err);
    }
  })();

  return {
    element,
    stop: () => {
      stopped = true;
      stopWatch?.();
      stopWatch = null;
    },
  };
}
