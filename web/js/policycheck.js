// A policy check of an export (POST /policy-checks): BC-RNN trained on its demos and rolled out in robosuite,
// its success rate with the 95% interval, beside the same check on every demo and on a random subset of the
// same size. Shown under a succeeded export; admins may start one.

import { api, withToken } from './api.js';
import { h, percent, setChildren } from './dom.js';
import { watchJob } from './events.js';
import { ACTIVE, progressView, statusChip } from './jobs.js';
import { isAdmin } from './session.js';
import { notify, showError } from './toast.js';

const DEFAULT_EPOCHS = 50;
const RUNS = [['selection', 'This export'], ['all', 'All demos'], ['random', 'Random, same size']];

function runLine(name, run) {
  const [low, high] = run.interval_95;
  return h('li', { 'data-run': name },
    h('strong', {}, `${percent(run.success_rate)}`),
    ` ${RUNS.find(([key]) => key === name)[1]}: ${run.successes}/${run.episodes} rollouts succeeded`
    + ` (95% interval ${percent(low)}–${percent(high)}), ${run.demos} demos, mean length ${Math.round(run.mean_length)}`);
}

function checkView(check) {
  const done = check.status === 'succeeded' && check.results;
  return h('div', { class: 'policy-check', 'data-testid': `policy-check-${check.id}` },
    h('div', {}, 'Policy check ', statusChip(check.status), ` · ${check.episodes} rollouts, seed ${check.seed}`),
    done ? h('ul', { class: 'policy-runs' }, RUNS.filter(([key]) => check.results[key]).map(([key]) => runLine(key, check.results[key])))
      : ACTIVE.has(check.status) || check.error ? progressView(check) : null,
    done ? check.video_urls.map((url) => h('video', { src: withToken(url), controls: true, muted: true, width: 160 })) : null);
}

/** The newest policy check of an export, followed live, and (for admins) a button to start one. */
export function policyCheckPanel(exportId) {
  const box = h('div', { class: 'policy-checks' });
  let stop = null;

  function show(check) {
    setChildren(box, checkView(check));
    if (!ACTIVE.has(check.status) || stop) return;
    stop = watchJob(check.id, {
      onState: (state) => setChildren(box, checkView({ ...check, ...state })),
      onEnd: async () => {
        stop = null;
        try {
          show(await api(`/policy-checks/${check.id}`));
        } catch (err) {
          showError(err);
        }
      },
      onError: (err) => showError(err, `Following policy check ${check.id}`),
    });
  }

  // robomimic trains 2000 epochs; on a CPU worker that is days, so the button asks for a budget (docs/service.md)
  const epochs = h('input', { type: 'number', min: 1, max: 1000000, value: DEFAULT_EPOCHS, id: `policy-epochs-${exportId}` });
  const button = h('button', {
    type: 'button',
    onclick: async () => {
      button.disabled = true;
      try {
        const check = await api('/policy-checks', {
          method: 'POST',
          body: { export_id: exportId, compare: true, hyperparameters: { epochs: Number(epochs.value) } },
        });
        notify('Policy check started: training on the export, then on all demos and a random subset.', 'success');
        show(check);
      } catch (err) {
        showError(err, 'Could not start a policy check');
      } finally {
        button.disabled = false;
      }
    },
  }, 'Check with a policy');

  api('/policy-checks', { query: { source_id: exportId, limit: 1 } })
    .then((page) => { if (page.items.length) show(page.items[0]); })
    .catch((err) => setChildren(box, h('span', { class: 'error-text' }, `Could not list policy checks: ${err.message}`)));
  return {
    element: h('div', {},
      isAdmin() ? h('div', { class: 'inline-form' }, button, h('label', { for: epochs.id }, 'epochs'), epochs) : null, box),
    stop() { if (stop) stop(); },
  };
}
