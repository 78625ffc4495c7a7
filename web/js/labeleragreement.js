// The team panel of the labeling page: how well the labelers agree (Cohen's kappa per pair, Fleiss' for all),
// the demos they disagree on (each opens the demo), and, for admins, the dataset's labeling settings: blind
// labeling and the consensus rule train jobs read labels by.

import { api } from './api.js';
import { h, labelChip, setChildren } from './dom.js';
import { isAdmin } from './session.js';
import { notify, showError } from './toast.js';

const RULES = [
  { value: 'latest', text: 'latest label' },
  { value: 'majority', text: 'majority of labelers' },
  { value: 'unanimous', text: 'unanimous labelers' },
];

const kappa = (value) => (value === null || value === undefined ? 'n/a' : value.toFixed(2));

export class AgreementPanel {
  /** onOpenDemo(name): show a demo the labelers disagree on. */
  constructor(dataset, { onOpenDemo }) {
    this.dataset = dataset;
    this.onOpenDemo = onOpenDemo;
    this.body = h('div', { class: 'agreement-body', 'data-testid': 'agreement' });
    this.element = h('details', {
      class: 'card agreement-box',
      ontoggle: () => { if (this.element.open) this.refresh(); },
    }, h('summary', {}, "Labelers' agreement"), this.settingsForm(), this.body);
  }

  settingsForm() {
    if (!isAdmin()) return null;
    const blind = h('input', {
      type: 'checkbox', checked: this.dataset.blind_labeling,
      onchange: (event) => this.save({ blind_labeling: event.target.checked }),
    });
    const rule = h('select', {
      id: 'label-consensus',
      onchange: (event) => { this.save({ label_consensus: event.target.value }); event.target.blur(); },
    }, RULES.map((r) => h('option', { value: r.value, selected: r.value === this.dataset.label_consensus }, r.text)));
    return h('div', { class: 'labeling-settings', role: 'group', 'aria-label': 'Labeling settings' },
      h('label', { class: 'check' }, blind, 'blind labeling: labelers see no sources or filter keys'),
      h('label', { class: 'inline', for: 'label-consensus' }, h('span', {}, 'Training reads the'), rule));
  }

  async save(change) {
    try {
      const saved = await api(`/datasets/${this.dataset.id}/labeling-settings`, { method: 'PUT', body: change });
      Object.assign(this.dataset, { blind_labeling: saved.blind_labeling, label_consensus: saved.label_consensus });
      notify(`Labeling settings saved: blind labeling ${saved.blind_labeling ? 'on' : 'off'}; training reads ${saved.consensus_meaning}.`, 'success');
      if (this.element.open) this.refresh();
    } catch (err) {
      showError(err, 'Could not save the labeling settings');
    }
  }

  async refresh() {
    let found;
    try {
      found = await api(`/datasets/${this.dataset.id}/label-agreement`, { query: { limit: 50 } });
    } catch (err) {
      setChildren(this.body, h('p', { class: 'error-text' }, err.message));
      return;
    }
    if (found.labelers.length < 2) {
      setChildren(this.body, h('p', { class: 'muted' },
        found.labelers.length ? `Only ${found.labelers[0].name} has labeled: agreement needs two labelers.`
          : 'No one has labeled yet.'));
      return;
    }
    const group = found.all_labelers;
    setChildren(this.body,
      h('p', { class: 'small' }, found.labelers.map((l) => `${l.name}: ${l.labeled}`).join(' · ')),
      h('table', { class: 'data-table compact', 'aria-label': 'Agreement between labelers' },
        h('thead', {}, h('tr', {}, ['Labelers', 'Both labeled', 'Same label', "Cohen's κ"].map((t) => h('th', { scope: 'col' }, t)))),
        h('tbody', {}, found.pairs.map((p) => h('tr', {},
          h('td', {}, p.labelers.join(' & ')), h('td', { class: 'num' }, p.demos),
          h('td', { class: 'num' }, p.agreement === null ? 'n/a' : `${Math.round(p.agreement * 100)}%`),
          h('td', { class: 'num', 'data-testid': 'cohen-kappa' }, kappa(p.cohen_kappa)))))),
      group && group.labelers.length > 2
        ? h('p', { class: 'small', 'data-testid': 'fleiss-kappa' },
          `Fleiss' κ over the ${group.demos} demos all ${group.labelers.length} labeled: ${kappa(group.fleiss_kappa)}`)
        : null,
      h('p', { class: 'small' }, `${found.training_demos} demos have a label for training by the ${found.label_consensus} rule.`),
      h('h3', {}, `Disagreements (${found.disagreements_total})`),
      found.disagreements.length
        ? h('ul', { class: 'disagreements', 'aria-label': 'Disagreements' }, found.disagreements.map((d) => h('li', {},
          h('button', { type: 'button', class: 'link', onclick: () => this.onOpenDemo(d.demo) }, d.demo), ' ',
          Object.entries(d.labels).map(([who, label]) => h('span', { class: 'who' }, `${who} `, labelChip(label))))))
        : h('p', { class: 'muted' }, 'None: every demo two labelers labeled got the same label.'));
  }
}
