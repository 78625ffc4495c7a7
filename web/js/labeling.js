// The labeling page: a demo table (paging, sorting, filters, or a suggested order that needs no labels) beside
// the chosen demo's plots and frames, with buttons and keys to label it (1 good, 2 okay, 3 bad, 0 clear) and
// move on (j next, k previous, u next unlabeled, n the suggested next), the label progress per level, and who
// labeled the demo when. Ctrl/Shift-click selects several rows, which the label keys then label in one act; z
// undoes the last act; ? lists the keys. A blind labeler's table has no source column (the server sends none),
// and every label, count and suggestion on the page is the labeler's own (the server sends only theirs).

import { api } from './api.js';
import { datasetHeader } from './datasetnav.js';
import { DemoView } from './demoview.js';
import { formatDate, h, labelChip, plural, scrollRowIntoView, setChildren } from './dom.js';
import { AgreementPanel } from './labeleragreement.js';
import { showKeyHelp } from './keyhelp.js';
import { importLabelsDialog } from './labelimport.js';
import { labelBar } from './labelbar.js';
import { replaceHash } from './router.js';
import { isAdmin } from './session.js';
import { SortHeader, nextSort } from './sortheader.js';
import { notify, showError } from './toast.js';

const PAGE_SIZE = 50;
const ADVANCE_KEY = 'discern.advanceAfterLabel';
const LABEL_KEYS = { 1: 'good', 2: 'okay', 3: 'bad', 0: null };
const COLUMNS = [
  { key: 'name', title: 'Demo' },
  { key: 'length', title: 'Length', num: true },
  { key: 'source', title: 'Source' },
  { key: 'label', title: 'Label' },
];
// Label-free orders the server computes from the file (GET .../suggested-order); '' is the table's own sorting.
const ORDERS = [
  { value: '', text: 'dataset order' },
  { value: 'sparc', text: 'sparc (smoothest first)' },
  { value: 'jerk', text: 'jerk (least jerk first)' },
  { value: 'psd', text: 'psd (least jitter first)' },
];

/** True when a key press belongs to a form field (typing a number must not label a demo). */
function typingInto(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable || target.tagName === 'TEXTAREA' || target.tagName === 'SELECT') return true;
  if (target.tagName !== 'INPUT') return false;
  return !['checkbox', 'radio', 'range', 'button', 'submit'].includes(target.type);
}

class Labeler {
  constructor(dataset, initialDemo) {
    this.dataset = dataset;
    this.sort = 'name';
    this.order = ''; // a label-free method while the table shows its suggested order
    this.offset = 0;
    this.filters = { labels: new Set(), unlabeled: false, source: '', filterKey: '' };
    this.items = [];
    this.total = 0;
    this.current = initialDemo || null;
    this.marked = new Set(); // rows selected for a batch label (ctrl/shift-click)
    this.anchor = null; // where a shift-click range starts
    this.columns = COLUMNS.filter((c) => !(c.key === 'source' && dataset.hidden));
    this.countsRequest = 0;
    this.countsShown = 0;
    this.advance = localStorage.getItem(ADVANCE_KEY) !== 'false';
    this.demoView = new DemoView(dataset, { onError: (err) => showError(err) });

    this.countsBox = h('div', { class: 'counts-box', 'data-testid': 'label-counts' });
    this.tableBody = h('tbody');
    this.head = new SortHeader(this.columns, (key) => {
      this.sort = this.order ? key : nextSort(this.sort, key); // from a suggested order, a column sorts upwards
      this.order = ''; // sorting by a column leaves the suggested order
      this.orderSelect.value = '';
      this.orderNote.hidden = true;
      this.reload();
    });
    this.pager = h('div', { class: 'pager' });
    this.demoPanel = h('section', { class: 'card demo-panel', 'aria-labelledby': 'demo-title' });
    this.markBar = h('div', { class: 'mark-bar', 'data-testid': 'mark-bar', role: 'status', hidden: true });
    this.agreement = new AgreementPanel(dataset, { onOpenDemo: (name) => this.select(name) });
    this.element = h('section', { class: 'page page-wide' },
      datasetHeader(dataset, 'label'),
      h('div', { class: 'toolbar' }, this.countsBox,
        dataset.hidden ? h('span', { class: 'muted small blind-note', 'data-testid': 'blind-note' },
          'Blind labeling: sources, filter keys and other labelers\' labels are hidden; you see your own') : null,
        isAdmin() ? h('button', { type: 'button', onclick: () => this.importLabels() }, 'Import labels from masks…') : null),
      h('div', { class: 'split' },
        h('section', { class: 'card demo-list', 'aria-labelledby': 'demos-title' },
          h('h2', { id: 'demos-title' }, 'Demos'),
          this.orderBar(),
          this.filterBar(),
          this.markBar,
          h('div', { class: 'table-wrap scroll' },
            h('table', { class: 'data-table compact', 'aria-label': 'Demos' }, this.head.element, this.tableBody)),
          this.pager,
          this.agreement.element),
        this.demoPanel));
    this.onKey = (event) => this.handleKey(event);
    document.addEventListener('keydown', this.onKey);
  }

  destroy() {
    document.removeEventListener('keydown', this.onKey);
    this.demoView.destroy();
  }

  // ------------------------------------------------------------------ the list

  /** The suggested-order select, and one line saying what the chosen order means (the server's words). */
  orderBar() {
    this.orderNote = h('p', { class: 'muted small order-note', 'data-testid': 'order-note', hidden: true });
    this.orderSelect = h('select', {
      id: 'suggested-order',
      onchange: (event) => {
        this.order = event.target.value;
        event.target.blur(); // hand the keys back to the shortcuts
        if (!this.order) this.orderNote.hidden = true;
        this.reload();
      },
    }, ORDERS.map((o) => h('option', { value: o.value }, o.text)));
    return h('div', { class: 'order-bar' },
      h('label', { class: 'inline', for: 'suggested-order' }, h('span', {}, 'Suggested order'), this.orderSelect),
      this.orderNote);
  }

  /** What a row's tooltip says of its place in the suggested order. */
  scoreNote(demo) {
    if (!this.order) return null;
    if (demo.score === null || demo.score === undefined) return `${this.order}: no score (${demo.problem || 'not scored'})`;
    return `${this.order} score ${Number(demo.score.toPrecision(3))}, rank ${demo.rank}`;
  }

  filterBar() {
    const labelBox = (value, text) => h('label', { class: 'check' },
      h('input', {
        type: 'checkbox', value,
        onchange: (event) => {
          if (value === 'unlabeled') this.filters.unlabeled = event.target.checked;
          else if (event.target.checked) this.filters.labels.add(value);
          else this.filters.labels.delete(value);
          this.reload();
        },
      }), text);
    const select = (label, options, onchange) => h('label', { class: 'inline' }, h('span', {}, label),
      h('select', {
        onchange: (event) => {
          onchange(event.target.value);
          event.target.blur(); // hand the keys back to the shortcuts
        },
      },
        h('option', { value: '' }, 'all'), options.map((o) => h('option', { value: o }, o))));
    return h('div', { class: 'filters', role: 'group', 'aria-label': 'Filters' },
      h('fieldset', { class: 'inline-fieldset' }, h('legend', {}, 'Label'),
        labelBox('good', 'good'), labelBox('okay', 'okay'), labelBox('bad', 'bad'), labelBox('unlabeled', 'unlabeled')),
      this.dataset.sources.length
        ? select('Source', this.dataset.sources, (v) => { this.filters.source = v; this.reload(); }) : null,
      this.dataset.filter_keys.length
        ? select('Filter key', this.dataset.filter_keys.map((k) => k.name), (v) => { this.filters.filterKey = v; this.reload(); })
        : null);
  }

  query(offset, limit = PAGE_SIZE) {
    const { labels, unlabeled, source, filterKey } = this.filters;
    return {
      offset, limit, sort: this.sort, label: [...labels],
      unlabeled: unlabeled ? 'true' : null, source: source || null, filter_key: filterKey || null,
    };
  }

  async fetchPage(offset) {
    if (!this.order) return api(`/datasets/${this.dataset.id}/demos`, { query: this.query(offset) });
    const page = await api(`/datasets/${this.dataset.id}/suggested-order`,
      { query: { ...this.query(offset), sort: null, method: this.order } });
    if (page.method === this.order) setChildren(this.orderNote, page.description).hidden = false;
    return page;
  }

  async load(offset = this.offset) {
    const asked = (this.loads = (this.loads || 0) + 1);
    try {
      const page = await this.fetchPage(offset);
      if (asked !== this.loads) return true; // a later load (another sort, filter or page) answers instead
      this.offset = offset;
      this.items = page.items;
      this.total = page.total;
      this.renderTable();
      return true;
    } catch (err) {
      setChildren(this.tableBody, h('tr', {}, h('td', { colspan: this.columns.length, class: 'error-text' }, err.message)));
      showError(err, 'Could not list the demos');
      return false;
    }
  }

  reload() {
    this.load(0);
  }

  renderTable() {
    this.head.show(this.order ? null : this.sort); // a suggested order is sorted by its score alone
    if (!this.items.length) {
      setChildren(this.tableBody, h('tr', {}, h('td', { colspan: this.columns.length, class: 'empty' }, 'No demos match these filters.')));
    } else {
      setChildren(this.tableBody, this.items.map((demo) => h('tr', {
        class: [demo.name === this.current ? 'selected' : '', this.marked.has(demo.name) ? 'marked' : ''].join(' ').trim() || null,
        'aria-selected': String(demo.name === this.current),
        'data-demo': demo.name,
        'data-marked': this.marked.has(demo.name) ? 'true' : null,
        title: this.scoreNote(demo),
        onclick: (e) => this.clickRow(demo.name, e),
      },
      h('td', {}, h('button', { type: 'button', class: 'link', onclick: (e) => { e.stopPropagation(); this.clickRow(demo.name, e); } }, demo.name)),
      h('td', { class: 'num' }, demo.length),
      this.dataset.hidden ? null : h('td', {}, demo.source || '—'),
      h('td', { class: 'label-cell' }, labelChip(demo.label)))));
    }
    this.renderMarks();
    const last = Math.min(this.offset + this.items.length, this.total);
    setChildren(this.pager,
      h('button', { type: 'button', disabled: this.offset === 0, onclick: () => this.load(Math.max(0, this.offset - PAGE_SIZE)) }, '← Previous page'),
      h('span', { role: 'status' }, this.total ? `${this.offset + 1}–${last} of ${this.total}` : '0 demos'),
      h('button', { type: 'button', disabled: last >= this.total, onclick: () => this.load(this.offset + PAGE_SIZE) }, 'Next page →'));
  }

  // ------------------------------------------------------------------ several rows at once

  /** A plain click chooses one demo; Ctrl/Cmd-click adds or removes a row; Shift-click selects a range. */
  clickRow(name, event) {
    if (event.shiftKey || event.ctrlKey || event.metaKey) {
      event.preventDefault();
      window.getSelection()?.removeAllRanges(); // a shift-click would select the table's text
      if (!this.marked.size && this.current) this.marked.add(this.current);
      if (event.shiftKey && this.anchor) {
        const names = this.items.map((d) => d.name);
        const [a, b] = [names.indexOf(this.anchor), names.indexOf(name)];
        if (a >= 0 && b >= 0) names.slice(Math.min(a, b), Math.max(a, b) + 1).forEach((n) => this.marked.add(n));
        else this.marked.add(name);
      } else if (this.marked.has(name)) {
        this.marked.delete(name);
      } else {
        this.marked.add(name);
      }
      if (!event.shiftKey) this.anchor = name;
      this.renderMarks();
      return;
    }
    this.clearMarks();
    this.anchor = name;
    this.select(name);
  }

  clearMarks() {
    if (!this.marked.size) return;
    this.marked.clear();
    this.renderMarks();
  }

  renderMarks() {
    for (const row of this.tableBody.querySelectorAll('tr[data-demo]')) {
      const on = this.marked.has(row.dataset.demo);
      row.classList.toggle('marked', on);
      if (on) row.dataset.marked = 'true';
      else delete row.dataset.marked;
    }
    const n = this.marked.size;
    this.markBar.hidden = n < 2;
    if (n >= 2) {
      setChildren(this.markBar, h('strong', {}, `${n} demos selected`),
        ': 1 / 2 / 3 label them all, 0 clears them, Esc unselects ',
        h('button', { type: 'button', class: 'link', onclick: () => this.clearMarks() }, 'unselect'));
    }
  }

  /** Show labels the server now holds in the table, the current demo's panel and the counts. */
  showLabels(labels) {
    for (const [name, label] of Object.entries(labels)) {
      const row = this.items.find((d) => d.name === name);
      if (row) row.label = label;
      const cell = this.tableBody.querySelector(`tr[data-demo="${CSS.escape(name)}"] td.label-cell`);
      if (cell) setChildren(cell, labelChip(label));
      if (this.current === name) {
        this.demoPanel.querySelector('[data-testid="current-label"]')?.replaceChildren('Label: ', labelChip(label));
        this.demoPanel.querySelectorAll('.label-button').forEach((b) => {
          b.setAttribute('aria-pressed', String((b.dataset.label || null) === (label || null)));
        });
        this.loadHistory(name);
      }
    }
  }

  async labelMarked(label) {
    const demos = this.items.map((d) => d.name).filter((n) => this.marked.has(n))
      .concat([...this.marked].filter((n) => !this.items.some((d) => d.name === n)));
    try {
      const result = await api(`/datasets/${this.dataset.id}/label-batches`, { method: 'POST', body: { demos, label } });
      this.showLabels(Object.fromEntries(result.demos.map((n) => [n, result.label])));
      setChildren(this.countsBox, labelBar(result.counts));
      this.clearMarks();
      notify(`${plural(result.demos.length, 'demo')} ${label ? `labeled ${label}` : 'cleared'} in one act; z undoes it.`, 'success');
    } catch (err) {
      showError(err, 'Could not label the selected demos');
    }
  }

  async undo() {
    let result;
    try {
      result = await api(`/datasets/${this.dataset.id}/label-undo`, { method: 'POST' });
    } catch (err) {
      if (err.status === 409) notify(err.message);
      else showError(err, 'Could not undo');
      return;
    }
    this.showLabels(Object.fromEntries(result.restored.map((r) => [r.demo, r.label])));
    setChildren(this.countsBox, labelBar(result.counts));
    const kept = result.kept.length ? `; ${plural(result.kept.length, 'demo')} kept the label another labeler gave since` : '';
    notify(`Undid your ${result.undid_kind}: ${plural(result.restored.length, 'demo')} got back the label they had${kept}.`, 'success');
  }

  /** Jump to the suggested next demo: the one the latest model is least sure of, or the label-free order's next. */
  async labelNext() {
    let found;
    try {
      found = await api(`/datasets/${this.dataset.id}/label-next`, { query: { limit: 5 } });
    } catch (err) {
      showError(err, 'Could not suggest a demo');
      return;
    }
    const next = found.items.find((i) => i.demo !== this.current);
    if (!next) {
      notify('Nothing left to suggest: every demo is labeled.', 'success');
      return;
    }
    this.clearMarks();
    this.suggestion = `${next.why} (${found.note})`;
    await this.select(next.demo);
  }

  async refreshCounts() {
    const number = ++this.countsRequest;
    try {
      const counts = await api(`/datasets/${this.dataset.id}/label-counts`);
      if (number < this.countsShown) return; // an older answer arriving late
      this.countsShown = number;
      setChildren(this.countsBox, labelBar(counts));
    } catch (err) {
      showError(err, 'Could not count the labels');
    }
  }

  // ------------------------------------------------------------------ the chosen demo

  async select(name) {
    this.current = name;
    const note = this.suggestion;
    this.suggestion = null;
    replaceHash(`#/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}`);
    for (const row of this.tableBody.querySelectorAll('tr[data-demo]')) {
      const on = row.dataset.demo === name;
      row.classList.toggle('selected', on);
      row.setAttribute('aria-selected', String(on));
      if (on) scrollRowIntoView(row);
    }
    let demo = this.items.find((d) => d.name === name);
    try {
      const detail = await api(`/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}`);
      if (this.current !== name) return;
      demo = detail;
    } catch (err) {
      if (this.current !== name) return;
      if (!demo) {
        setChildren(this.demoPanel, h('p', { class: 'error-text', role: 'alert' }, err.message));
        showError(err);
        return;
      }
    }
    this.renderDemo(demo, note);
    this.demoView.show(name, { length: demo.length });
    this.loadHistory(name);
  }

  renderDemo(demo, suggestion = null) {
    const button = (label, text, key) => h('button', {
      type: 'button', class: `label-button label-${label || 'clear'}`, 'data-label': label || '',
      'aria-pressed': String((demo.label || null) === label),
      'aria-keyshortcuts': key,
      onclick: () => this.setLabel(label),
    }, text, h('kbd', {}, key));
    this.history = h('ul', { class: 'history', 'aria-label': 'Label history' });
    setChildren(this.demoPanel,
      h('div', { class: 'demo-head' },
        h('div', {},
          h('h2', { id: 'demo-title' }, demo.name),
          h('p', { class: 'muted' }, [plural(demo.length, 'step'), demo.source, demo.filter_keys?.length ? `in ${demo.filter_keys.join(', ')}` : null]
            .filter(Boolean).join(' · '))),
        h('div', { class: 'current-label', 'data-testid': 'current-label' }, 'Label: ', labelChip(demo.label))),
      suggestion ? h('p', { class: 'small suggestion-note', 'data-testid': 'suggestion-note' }, `Suggested: ${suggestion}`) : null,
      h('div', { class: 'label-actions', role: 'group', 'aria-label': 'Label this demo' },
        button('good', 'Good', '1'), button('okay', 'Okay', '2'), button('bad', 'Bad', '3'), button(null, 'Clear', '0'),
        // beside the label buttons, not across a wide toolbar: undo takes back what these just did
        h('span', { class: 'label-tools' },
          h('button', { type: 'button', onclick: () => this.undo(), 'aria-keyshortcuts': 'z' }, 'Undo', h('kbd', {}, 'z')),
          h('button', { type: 'button', onclick: () => showKeyHelp(), 'aria-keyshortcuts': '?' }, 'Keys', h('kbd', {}, '?')))),
      h('div', { class: 'nav-actions', role: 'group', 'aria-label': 'Move between demos' },
        h('button', { type: 'button', onclick: () => this.step(-1), 'aria-keyshortcuts': 'k' }, '← Previous', h('kbd', {}, 'k')),
        h('button', { type: 'button', onclick: () => this.step(1), 'aria-keyshortcuts': 'j' }, 'Next →', h('kbd', {}, 'j')),
        h('button', { type: 'button', onclick: () => this.nextUnlabeled(), 'aria-keyshortcuts': 'u' }, 'Next unlabeled', h('kbd', {}, 'u')),
        h('button', { type: 'button', onclick: () => this.labelNext(), 'aria-keyshortcuts': 'n' }, 'Label next', h('kbd', {}, 'n')),
        h('label', { class: 'check' }, h('input', {
          type: 'checkbox', checked: this.advance,
          onchange: (event) => {
            this.advance = event.target.checked;
            localStorage.setItem(ADVANCE_KEY, String(this.advance));
          },
        }), 'go to the next demo after labeling')),
      this.demoView.element,
      h('details', { class: 'history-box', open: true }, h('summary', {}, 'Who labeled it'), this.history));
  }

  async loadHistory(name) {
    try {
      const events = await api(`/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}/labels`);
      if (this.current !== name || !this.history) return;
      setChildren(this.history, events.length
        ? events.slice().reverse().map((e) => h('li', {},
          labelChip(e.label), ' by ', h('strong', {}, e.labeler), ` · ${formatDate(e.created_at)}`,
          e.origin !== 'api' ? h('span', { class: 'muted' }, ` · ${e.origin}`) : null))
        : h('li', { class: 'muted' }, 'Never labeled.'));
    } catch (err) {
      showError(err, 'Could not load the label history');
    }
  }

  async setLabel(label) {
    if (this.marked.size >= 2) {
      this.labelMarked(label);
      return;
    }
    this.clearMarks();
    const name = this.current;
    if (!name) return;
    const path = `/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}/label`;
    if (this.advance) this.step(1, { quiet: true });
    try {
      const result = await api(path, { method: 'PUT', body: { label } });
      const row = this.items.find((d) => d.name === name);
      if (row) row.label = result.label;
      const cell = this.tableBody.querySelector(`tr[data-demo="${CSS.escape(name)}"] td.label-cell`);
      if (cell) setChildren(cell, labelChip(result.label));
      if (this.current === name) {
        this.demoPanel.querySelector('[data-testid="current-label"]')?.replaceChildren('Label: ', labelChip(result.label));
        this.demoPanel.querySelectorAll('.label-button').forEach((b) => {
          b.setAttribute('aria-pressed', String((b.dataset.label || null) === (result.label || null)));
        });
        this.loadHistory(name);
      }
      this.refreshCounts();
    } catch (err) {
      showError(err, `Could not label ${name}`);
    }
  }

  /** The demo `delta` rows away in the table's order, across pages. */
  async step(delta, { quiet = false } = {}) {
    const index = this.items.findIndex((d) => d.name === this.current);
    const target = index + delta;
    if (index >= 0 && target >= 0 && target < this.items.length) {
      this.select(this.items[target].name);
      return;
    }
    const offset = delta > 0 ? this.offset + this.items.length : this.offset - PAGE_SIZE;
    if (index < 0 || offset < 0 || offset >= this.total) {
      if (!quiet) notify(delta > 0 ? 'That was the last demo in this list.' : 'That is the first demo in this list.');
      return;
    }
    if (await this.load(offset)) this.select(delta > 0 ? this.items[0].name : this.items[this.items.length - 1].name);
  }

  /** The next unlabeled demo after the current one in the table's order, wrapping round once. */
  async nextUnlabeled() {
    const index = this.items.findIndex((d) => d.name === this.current);
    const after = this.items.slice(index + 1).find((d) => !d.label);
    if (after) {
      this.select(after.name);
      return;
    }
    const start = this.offset + this.items.length;
    const offsets = [];
    for (let o = start; o < this.total; o += PAGE_SIZE) offsets.push(o);
    for (let o = 0; o < this.offset + Math.max(index, 0) + 1 && o < this.total; o += PAGE_SIZE) offsets.push(o);
    for (const offset of offsets) {
      let page;
      try {
        page = await this.fetchPage(offset);
      } catch (err) {
        showError(err, 'Could not look for unlabeled demos');
        return;
      }
      const found = page.items.find((d) => !d.label && d.name !== this.current);
      if (found) {
        this.offset = offset;
        this.items = page.items;
        this.total = page.total;
        this.renderTable();
        this.select(found.name);
        return;
      }
    }
    notify('Every demo in this list is labeled.', 'success');
  }

  handleKey(event) {
    if (typingInto(event.target) || document.querySelector('dialog[open]')) return;
    if ((event.ctrlKey || event.metaKey) && !event.altKey && event.key.toLowerCase() === 'z') {
      event.preventDefault();
      this.undo();
      return;
    }
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    if (event.key === '?') {
      event.preventDefault();
      showKeyHelp();
    } else if (event.key === 'z') {
      event.preventDefault();
      this.undo();
    } else if (event.key === 'n') {
      event.preventDefault();
      this.labelNext();
    } else if (event.key === 'Escape') {
      this.clearMarks();
    } else if (event.key in LABEL_KEYS) {
      event.preventDefault();
      this.setLabel(LABEL_KEYS[event.key]);
    } else if (event.key === 'j') {
      event.preventDefault();
      this.step(1);
    } else if (event.key === 'k') {
      event.preventDefault();
      this.step(-1);
    } else if (event.key === 'u') {
      event.preventDefault();
      this.nextUnlabeled();
    }
  }

  async importLabels() {
    const result = await importLabelsDialog(this.dataset);
    if (!result) return;
    notify(`Imported labels: ${plural(result.labeled, 'demo')} labeled, ${result.unchanged} unchanged, ${result.cleared} cleared.`, 'success');
    setChildren(this.countsBox, labelBar(result.counts));
    await this.load();
    if (this.current) this.select(this.current);
  }

  async start() {
    await Promise.all([this.load(0), this.refreshCounts()]);
    const first = this.current || this.items[0]?.name;
    if (first) this.select(first);
    else setChildren(this.demoPanel, h('p', { class: 'empty' }, 'This dataset has no demos.'));
  }
}

export async function labelingView(outlet, { id, demo }) {
  const wrapper = h('div', {}, h('p', { class: 'muted', role: 'status' }, 'Loading the dataset…'));
  outlet.append(wrapper);
  let dataset;
  try {
    dataset = await api(`/datasets/${id}`);
  } catch (err) {
    setChildren(wrapper, h('p', { class: 'error-text', role: 'alert' }, `Could not open dataset ${id}: ${err.message}`));
    showError(err);
    return undefined;
  }
  const labeler = new Labeler(dataset, demo);
  setChildren(wrapper, labeler.element);
  await labeler.start();
  return () => labeler.destroy();
}
