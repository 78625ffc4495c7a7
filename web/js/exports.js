// Exporting a selection of a ranking into a new robomimic file (`subset`: only the chosen demos; `mask`: the
// whole file plus a `discern_selected` filter key), following the export job, then a download link.

import { api, withToken } from './api.js';
import { formatBytes, formatDate, h, plural, setChildren } from './dom.js';
import { watchJob } from './events.js';
import { ACTIVE, progressView, statusChip } from './jobs.js';
import { policyCheckPanel } from './policycheck.js';
import { isAdmin } from './session.js';
import { notify, showError } from './toast.js';

function downloadLink(exp) {
  return h('a', {
    class: 'button primary', href: withToken(exp.download_url), download: exp.filename,
    'data-testid': `download-${exp.id}`,
  }, `Download ${exp.filename}`, exp.size_bytes !== null ? ` (${formatBytes(exp.size_bytes)})` : '');
}

function describeRule(rule) {
  if (rule.top_k !== undefined && rule.top_k !== null) return `top ${rule.top_k}`;
  if (rule.min_score !== undefined && rule.min_score !== null) return `score ≥ ${rule.min_score}`;
  if (rule.demos) return `${plural(rule.demos.length, 'chosen demo')}`;
  return JSON.stringify(rule);
}

/**
 * The export card of a ranking. selection() → {top_k} | {min_score} (what the page's selection control says)
 * and its count. Returns {element, stop, refresh(count)}.
 */
export function exportPanel(jobId, selection) {
  const list = h('ul', { class: 'export-list', 'aria-label': 'Exports' });
  const watchers = new Map();
  const mode = h('select', { id: 'export-mode' },
    h('option', { value: 'subset' }, 'subset: a file with only the selected demos'),
    h('option', { value: 'mask' }, 'mask: the whole file, with a discern_selected filter key'));
  const button = h('button', { type: 'submit', class: 'primary' }, 'Export');
  const error = h('div', { class: 'error-text', role: 'alert' });

  function row(exp) {
    const body = h('div', { class: 'export-state' });
    const render = (state) => {
      const ready = state.status === 'succeeded' && state.download_url;
      watchers.get(`policy-${exp.id}`)?.(); // a panel drawn before stops following its check
      const check = ready ? policyCheckPanel(exp.id) : null;
      if (check) watchers.set(`policy-${exp.id}`, check.stop);
      setChildren(body,
        statusChip(state.status),
        ready ? downloadLink(state) : ACTIVE.has(state.status) || state.error ? progressView(state) : null,
        check?.element);
    };
    render(exp);
    const item = h('li', { 'data-export-id': exp.id },
      h('div', {}, h('strong', { title: `job #${exp.id}` }, `Export ${exp.number}`), ` · ${exp.mode} · ${describeRule(exp.rule)} · ${plural(exp.demos.length, 'demo')}`,
        h('span', { class: 'muted small' }, ` · ${exp.created_by}, ${formatDate(exp.created_at)}`)),
      body);
    if (ACTIVE.has(exp.status)) {
      watchers.set(exp.id, watchJob(exp.id, {
        onState: (state) => render({ ...exp, ...state }),
        onEnd: async (state) => {
          watchers.delete(exp.id);
          try {
            const done = await api(`/exports/${exp.id}`);
            render(done);
            if (done.status === 'succeeded') notify(`Export ${exp.number} is ready to download.`, 'success');
            else if (done.error) showError(new Error(done.error), `Export ${exp.number} ${done.status}`);
          } catch (err) {
            render({ ...exp, ...state });
            showError(err);
          }
        },
        onError: (err) => showError(err, `Following export ${exp.number}`),
      }));
    }
    return item;
  }

  async function load() {
    try {
      const page = await api('/exports', { query: { job_id: jobId, limit: 20 } });
      setChildren(list, page.items.length ? page.items.map(row) : h('li', { class: 'muted' }, 'No exports of this ranking yet.'));
    } catch (err) {
      setChildren(list, h('li', { class: 'error-text' }, `Could not list the exports: ${err.message}`));
    }
  }

  const form = h('form', {
    class: 'export-form',
    onsubmit: async (event) => {
      event.preventDefault();
      error.textContent = '';
      const { rule } = selection();
      button.disabled = true;
      try {
        const exp = await api('/exports', { method: 'POST', body: { job_id: jobId, ...rule, mode: mode.value } });
        list.querySelector('li.muted')?.remove();
        list.prepend(row(exp));
        notify(`Export ${exp.number} started: ${plural(exp.demos.length, 'demo')}.`, 'success');
      } catch (err) {
        error.textContent = err.message;
        showError(err, 'Could not export');
      } finally {
        button.disabled = !isAdmin();
      }
    },
  },
  h('div', { class: 'inline-form' }, h('label', { for: 'export-mode' }, 'File'), mode, button),
  isAdmin() ? null : h('p', { class: 'note' }, 'Exporting needs the admin role; you may download exports an admin made.'),
  error);
  button.disabled = !isAdmin();

  load();
  return {
    element: h('section', { class: 'card', 'aria-labelledby': 'export-title' },
      h('h2', { id: 'export-title' }, 'Export the selection'), form, list),
    refresh(count) {
      button.textContent = `Export ${plural(count, 'demo')}`;
    },
    stop() {
      for (const stop of watchers.values()) stop();
    },
  };
}
