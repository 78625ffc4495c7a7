// The `?` overlay: every key of the labeling page, in a real <dialog> (Escape closes it).

import { h } from './dom.js';

export const KEYS = [
  ['1 / 2 / 3', 'label good / okay / bad (every selected demo, when several are)'],
  ['0', 'clear the label'],
  ['j / k', 'next / previous demo'],
  ['u', 'next unlabeled demo'],
  ['n', 'label next: the suggested demo (least sure to the model, or spread over the label-free order)'],
  ['z or Ctrl+Z', 'undo your last label act (a whole batch at once)'],
  ['Ctrl+click / Shift+click', 'add a row / a range of rows to the selection'],
  ['Esc', 'clear the selection'],
  ['?', 'this list'],
];

export function showKeyHelp() {
  const dialog = h('dialog', { class: 'dialog key-help', 'aria-labelledby': 'key-help-title' },
    h('form', { method: 'dialog' },
      h('h2', { id: 'key-help-title' }, 'Keyboard keys'),
      h('table', { class: 'data-table compact' },
        h('tbody', {}, KEYS.map(([key, what]) => h('tr', {}, h('th', { scope: 'row' }, h('kbd', {}, key)), h('td', {}, what))))),
      h('div', { class: 'actions' }, h('button', { type: 'submit', value: 'close' }, 'Close'))));
  dialog.addEventListener('close', () => dialog.remove());
  document.body.append(dialog);
  dialog.showModal();
  return dialog;
}
