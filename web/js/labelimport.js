// Admins: set labels from the file's own masks (robomimic MH files mark demos `better` / `okay` / `worse`),
// optionally only for the demos of one filter key, such as the paper's `familiar_known` split.

import { api } from './api.js';
import { h } from './dom.js';
import { showError } from './toast.js';

/** Resolves to the API's answer ({labeled, unchanged, cleared, counts}), or null if cancelled. */
export function importLabelsDialog(dataset) {
  const keys = dataset.filter_keys.map((k) => k.name);
  const sizes = Object.fromEntries(dataset.filter_keys.map((k) => [k.name, k.size]));
  const keyOption = (name) => h('option', { value: name }, `${name} (${sizes[name]})`);
  // Each level starts at the file's first quality key for it, from the server's default mapping (the one
  // table, worker/l2d/data.py MASK_LABELS: what the API imports when given no mapping).
  const defaults = Object.entries(dataset.default_label_mapping || {});
  const levelSelect = (level) => {
    const guess = defaults.find(([name, label]) => label === level && keys.includes(name))?.[0] || '';
    return h('select', { id: `import-${level}`, name: level },
      h('option', { value: '' }, '— none —'),
      keys.map((name) => {
        const option = keyOption(name);
        option.selected = name === guess;
        return option;
      }));
  };
  const selects = { good: levelSelect('good'), okay: levelSelect('okay'), bad: levelSelect('bad') };
  const scope = h('select', { id: 'import-scope' }, h('option', { value: '' }, 'every demo'), keys.map(keyOption));
  const clearOthers = h('input', { type: 'checkbox', id: 'import-clear' });
  const error = h('p', { class: 'error-text', role: 'alert' });
  const submit = h('button', { type: 'submit', class: 'primary' }, 'Import labels');

  return new Promise((resolve) => {
    let result = null;
    const dialog = h('dialog', { class: 'dialog', 'aria-labelledby': 'import-title' },
      h('form', {
        onsubmit: async (event) => {
          event.preventDefault();
          const mapping = {};
          for (const [level, select] of Object.entries(selects)) if (select.value) mapping[select.value] = level;
          if (!Object.keys(mapping).length) {
            error.textContent = 'Choose the filter key of at least one level.';
            return;
          }
          submit.disabled = true;
          error.textContent = '';
          try {
            result = await api(`/datasets/${dataset.id}/label-imports`, {
              method: 'POST',
              body: { mapping, filter_key: scope.value || null, clear_others: clearOthers.checked },
            });
            dialog.close();
          } catch (err) {
            error.textContent = err.message;
            showError(err, 'Could not import the labels');
            submit.disabled = false;
          }
        },
      },
      h('h2', { id: 'import-title' }, 'Import labels from the file’s masks'),
      keys.length
        ? [
          h('p', { class: 'muted' }, 'Each level takes the demos of the filter key you choose for it. Labels set here are recorded with your name.'),
          h('div', { class: 'form-grid' },
            ['good', 'okay', 'bad'].map((level) => [h('label', { for: `import-${level}` }, `${level} ←`), selects[level]]),
            h('label', { for: 'import-scope' }, 'Only demos in'), scope),
          h('label', { class: 'check' }, clearOthers, 'remove the labels of every demo this import does not label'),
        ]
        : h('p', {}, 'This file has no filter keys to import labels from.'),
      error,
      h('div', { class: 'actions' },
        h('button', { type: 'button', onclick: () => dialog.close() }, 'Cancel'),
        keys.length ? submit : null)));
    dialog.addEventListener('close', () => {
      dialog.remove();
      resolve(result);
    });
    document.body.append(dialog);
    dialog.showModal();
  });
}
