// Jobs as the pages show them: a status chip, a progress bar with the worker's message, and the job list of a
// dataset (kept current by polling while any of them is queued or running).

import { api } from './api.js';
import { formatDate, h, percent, setChildren } from './dom.js';
import { isAdmin } from './session.js';
import { notify, showError } from './toast.js';

const POLL_MS = 2000;
export const ACTIVE = new Set(['queued', 'running']);

export function statusChip(status) {
  return h('span', { class: `status status-${status}`, 'data-status': status }, status);
}

/** A progress bar with the job's message; `error` (if failed) in its own line. */
export function progressView(job) {
  const value = Math.round((job.progress || 0) * 100);
  return h('div', { class: 'job-progress' },
    h('div', { class: 'progress-line' },
      h('progress', { max: 100, value, 'aria-label': `Progress of job ${job.id}` }),
      h('span', { class: 'progress-text' }, percent(job.progress || 0))),
    h('div', { class: 'job-message', 'data-testid': 'job-message' }, job.message || (job.status === 'queued' ? 'waiting for a worker' : '')),
    job.error ? h('div', { class: 'error-text', role: 'alert' }, job.error) : null);
}

export async function cancelJob(job, path = `/jobs/${job.id}/cancel`) {
  try {
    await api(path, { method: 'POST' });
    notify(`Cancelled job ${job.id}.`, 'success');
    return true;
  } catch (err) {
    showError(err, `Could not cancel job ${job.id}`);
    return false;
  }
}

function describeLabels(counts) {
  if (!counts) return '—';
  return Object.entries(counts).map(([label, n]) => `${n} ${label}`).join(', ');
}

/** The jobs that read a dataset, newest first; returns {element, stop}. */
export function jobList(datasetId) {
  const body = h('div', { class: 'table-wrap' }, h('p', { class: 'muted', role: 'status' }, 'Loading jobs…'));
  let timer = null;
  let stopped = false;

  async function load() {
    timer = null;
    let page;
    try {
      // Rankings only: exports are listed with their ranking, recordings behind "Open in Rerun".
      page = await api('/jobs', { query: { dataset_id: datasetId, kind: ['train', 'score'], limit: 50 } });
    } catch (err) {
      setChildren(body, h('p', { class: 'error-text', role: 'alert' }, `Could not list the jobs: ${err.message}`));
      return;
    }
    if (stopped) return;
    const jobs = page.items;
    if (!jobs.length) {
      setChildren(body, h('p', { class: 'empty' }, 'No jobs yet.'));
    } else {
      setChildren(body, h('table', { class: 'data-table', 'aria-label': 'Jobs' },
        h('thead', {}, h('tr', {}, ['Job', 'Kind', 'Method', 'Status', 'Progress', 'Labels', 'Ranks', 'Started by', '']
          .map((t) => h('th', { scope: 'col' }, t)))),
        h('tbody', {}, jobs.map((job) => h('tr', { 'data-job-id': job.id },
          h('td', {}, h('a', { href: `#/jobs/${job.id}` }, `#${job.id}`)),
          h('td', {}, job.kind),
          h('td', {}, job.method || '—'),
          h('td', {}, statusChip(job.status)),
          h('td', { class: 'progress-cell' }, progressView(job)),
          h('td', {}, describeLabels(job.label_counts)),
          h('td', { class: 'num' }, job.demos_to_rank ?? '—'),
          h('td', {}, job.created_by, h('div', { class: 'muted small' }, formatDate(job.created_at))),
          h('td', {}, h('div', { class: 'row-actions' },
            h('a', { class: 'button', href: `#/jobs/${job.id}` }, job.status === 'succeeded' ? 'Results' : 'Open'),
            isAdmin() && ACTIVE.has(job.status)
              ? h('button', {
                type: 'button', class: 'danger', 'aria-label': `Cancel job ${job.id}`,
                onclick: async () => { if (await cancelJob(job)) load(); },
              }, 'Cancel')
              : null)))))));
    }
    if (!stopped && jobs.some((j) => ACTIVE.has(j.status))) timer = setTimeout(load, POLL_MS);
  }

  load();
  return {
    element: body,
    reload: () => {
      if (timer) clearTimeout(timer);
      load();
    },
    stop: () => {
      stopped = true;
      if (timer) clearTimeout(timer);
    },
  };
}
