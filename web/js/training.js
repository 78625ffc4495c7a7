// The training page of a dataset: a Train button with the defaults of L2DConfig, an advanced panel (method,
// which demos to rank, hyperparameters, observation keys), the server's refusal shown as it is (e.g. too few
// labels), and the dataset's jobs.

import { api } from './api.js';
import { datasetHeader } from './datasetnav.js';
import { h, plural, setChildren } from './dom.js';
import { jobList } from './jobs.js';
import { BOOLEAN_FIELDS, CHOICE_FIELDS, METHOD_NAMES, NUMBER_FIELDS } from './l2dconfig.js';
import { labelBar } from './labelbar.js';
import { navigate } from './router.js';
import { getMe, isAdmin } from './session.js';
import { notify, showError } from './toast.js';

/** Low-dimensional obs keys, which the method can learn from. */
function learnableKeys(dataset) {
  return Object.entries(dataset.obs_keys).filter(([, info]) => info.shape.length <= 1).map(([key]) => key);
}

/** A number input's step, min and max, from the limits the server serves for its field (L2DConfig's). */
function numberLimits(limits = {}) {
  return {
    step: limits.type === 'integer' ? 1 : 'any',
    min: limits.minimum ?? limits.exclusive_minimum, // above an exclusive minimum (> 0): the server says so
    max: limits.maximum,
  };
}

function trainForm(dataset, datasets, { defaults, limits = {}, methods, label_free: labelFree = [] }, onSubmitted) {
  const learnable = learnableKeys(dataset);
  // L2D's default keys where the file has them; without any, every low-dimensional key.
  const defaultKeys = defaults.obs_keys;
  const preferred = defaultKeys.filter((k) => learnable.includes(k));
  const initialKeys = preferred.length ? preferred : learnable;

  const method = h('select', { id: 'train-method', name: 'method' }, methods.map((m) => h('option', { value: m }, METHOD_NAMES[m] || m)));
  const scopeRadio = (value, text, checked) => h('label', { class: 'check' },
    h('input', { type: 'radio', name: 'scope', value, checked }), text);
  const others = datasets.filter((d) => d.id !== dataset.id);
  const target = h('select', { id: 'train-target', name: 'target' },
    h('option', { value: '' }, `this dataset (${dataset.name})`),
    others.map((d) => h('option', { value: d.id }, `${d.name} (#${d.id})`)));
  const numbers = NUMBER_FIELDS.map((field) => ({
    field,
    input: h('input', {
      id: `hp-${field.name}`, name: field.name, type: 'number', ...numberLimits(limits[field.name]),
      placeholder: String(defaults[field.name]), inputmode: 'decimal',
    }),
  }));
  const booleans = BOOLEAN_FIELDS.map((field) => ({
    field, input: h('input', { id: `hp-${field.name}`, type: 'checkbox', checked: defaults[field.name] }),
  }));
  const choices = CHOICE_FIELDS.map((field) => ({
    field,
    input: h('select', { id: `hp-${field.name}` }, (limits[field.name]?.choices || [defaults[field.name]]).map(
      (value) => h('option', { value, selected: value === defaults[field.name] }, value))),
  }));
  const obsBoxes = learnable.map((key) => h('input', { type: 'checkbox', value: key, checked: initialKeys.includes(key) }));
  const error = h('div', { class: 'error-text', role: 'alert', 'data-testid': 'train-error' });
  const submit = h('button', { type: 'submit', class: 'primary' }, 'Train');

  function hyperparameters() {
    const values = {};
    for (const { field, input } of numbers) {
      if (input.value === '') continue;
      values[field.name] = Number(input.value); // the server says which value is out of range, and why
    }
    for (const { field, input } of booleans) if (input.checked !== defaults[field.name]) values[field.name] = input.checked;
    for (const { field, input } of choices) if (input.value !== defaults[field.name]) values[field.name] = input.value;
    const keys = obsBoxes.filter((b) => b.checked).map((b) => b.value);
    const isDefault = keys.length === defaultKeys.length && defaultKeys.every((k) => keys.includes(k));
    if (!isDefault) values.obs_keys = keys;
    return values;
  }

  const form = h('form', {
    class: 'train-form',
    'aria-labelledby': 'train-title',
    onsubmit: async (event) => {
      event.preventDefault();
      error.textContent = '';
      submit.disabled = true;
      const body = {
        dataset_id: dataset.id,
        method: method.value,
        scope: form.querySelector('input[name="scope"]:checked').value,
        // A label-free method trains nothing and takes no hyperparameters (the server refuses any).
        hyperparameters: labelFree.includes(method.value) ? {} : hyperparameters(),
      };
      if (target.value) body.target_dataset_id = Number(target.value);
      try {
        const job = await api('/jobs', { method: 'POST', body });
        notify(`Job ${job.id} queued: ranking ${plural(job.demos_to_rank, 'demo')}.`, 'success');
        onSubmitted(job);
      } catch (err) {
        error.textContent = err.message;
        showError(err, 'Could not start training');
      } finally {
        submit.disabled = false;
      }
    },
  },
  h('h2', { id: 'train-title' }, 'Train and rank'),
  h('p', { class: 'muted' }, 'Trains on the labeled demos (at least two levels, a few demos in each) and ranks the others.'),
  h('div', { class: 'form-grid' },
    h('label', { for: 'train-method' }, 'Method'), method,
    h('span', { class: 'label' }, 'Rank'), h('div', { role: 'radiogroup', 'aria-label': 'Demos to rank' },
      scopeRadio('unlabeled', 'the unlabeled demos', true), scopeRadio('all', 'all demos', false))),
  h('details', { class: 'advanced' },
    h('summary', {}, 'Advanced'),
    h('div', { class: 'form-grid' },
      h('label', { for: 'train-target' }, 'Rank the demos of'), target,
      numbers.map(({ field, input }) => [
        h('label', { for: input.id }, field.label),
        h('div', {}, input, field.help ? h('span', { class: 'muted small' }, ` ${field.help}`) : null)]),
      choices.map(({ field, input }) => [
        h('label', { for: input.id }, field.label),
        h('div', {}, input, field.help ? h('span', { class: 'muted small' }, ` ${field.help}`) : null)]),
      h('span', { class: 'label' }, 'Features'), h('div', {}, booleans.map(({ field, input }) => h('label', { class: 'check' }, input, field.label))),
      h('span', { class: 'label' }, 'Observation keys'),
      h('div', { role: 'group', 'aria-label': 'Observation keys' },
        obsBoxes.map((box) => h('label', { class: 'check' }, box, box.value))))),
  error,
  h('div', { class: 'actions' }, submit));
  return form;
}

export async function trainingView(outlet, { id }) {
  const wrapper = h('div', {}, h('p', { class: 'muted', role: 'status' }, 'Loading the dataset…'));
  outlet.append(wrapper);
  let dataset;
  let datasets;
  let hyperparameters;
  try {
    [dataset, datasets, hyperparameters] = await Promise.all([
      api(`/datasets/${id}`), api('/datasets'), api('/jobs/hyperparameters')]);
  } catch (err) {
    setChildren(wrapper, h('p', { class: 'error-text', role: 'alert' }, `Could not open dataset ${id}: ${err.message}`));
    showError(err);
    return undefined;
  }
  const jobs = jobList(dataset.id);
  const me = getMe();
  setChildren(wrapper, h('section', { class: 'page' },
    datasetHeader(dataset, 'train'),
    h('section', { class: 'card' }, h('h2', {}, 'Labels'), labelBar(dataset.label_counts),
      h('p', {}, h('a', { href: `#/datasets/${dataset.id}` }, 'Label more demos'))),
    h('section', { class: 'card' }, isAdmin()
      ? trainForm(dataset, datasets, hyperparameters, (job) => navigate(`#/jobs/${job.id}`))
      : [h('h2', {}, 'Train and rank'),
        h('p', { class: 'note' }, `Training needs the admin role; you are signed in as ${me.name} (${me.role}). Ask an admin to train once the demos are labeled.`),
        h('button', { type: 'button', class: 'primary', disabled: true }, 'Train')]),
    h('section', { class: 'card', 'aria-labelledby': 'jobs-title' }, h('h2', { id: 'jobs-title' }, 'Jobs'), jobs.element)));
  return () => jobs.stop();
}
