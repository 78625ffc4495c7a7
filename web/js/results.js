// A job's page: live progress while it runs (with cancel), then for a ranking: the ranked demos with paging,
// a top-K or minimum-score selection (and how many demos it selects), the chosen demo's channels with its
// segment score timeline underneath, Rerun recordings, and exports of the selection.

import { api, fetchAll } from './api.js';
import { DemoView } from './demoview.js';
import { ScoreHistogram, withScale } from './plots.js';
import { formatDate, formatScore, h, labelChip, percent, plural, scrollRowIntoView, setChildren } from './dom.js';
import { FINISHED, watchJob } from './events.js';
import { exportPanel } from './exports.js';
import { ACTIVE, cancelJob, progressView, statusChip } from './jobs.js';
import { demoRecording, rankingRecording } from './rerun.js';
import { replaceHash } from './router.js';
import { isAdmin } from './session.js';
import { SortHeader, nextSort } from './sortheader.js';
import { showError } from './toast.js';

const PAGE_SIZE = 25;
/** The table's columns. The share of good segments only where it is what ranks (scoring fraction_good): beside
 * another score it orders the demos differently and reads as a second, conflicting ranking. */
function columns(job) {
  const byFraction = job.config?.scoring === 'fraction_good';
  return [
    { key: 'rank', title: 'Rank', num: true },
    { key: 'name', title: 'Demo' },
    { key: 'score', title: 'Score', num: true, help: 'the score that ranks (higher is better)' },
    byFraction ? { key: 'fraction_good', title: 'Frac. good', num: true, help: 'fraction of good segments' } : null,
    { key: null, title: 'Predicted', help: 'predicted label' },
    { key: null, title: 'Human', help: 'human label' },
    { key: null, title: 'Source' },
  ].filter(Boolean);
}

function figureText(figure) {
  if (!figure) return '—';
  return `${figure.value.toFixed(2)} (${figure.low.toFixed(2)}–${figure.high.toFixed(2)})`;
}

/** One row of the agreement table: what was compared, then ROC-AUC and precision at the cut, or why not. */
function agreementRow(what, figures, note, testid) {
  if (!figures) {
    return h('tr', { 'data-testid': testid }, h('th', { scope: 'row' }, what),
      h('td', { colspan: 2, class: 'muted' }, note || 'not measured'));
  }
  const cut = `top ${Math.round(figures.cut_fraction * 100)} %`;
  return h('tr', { 'data-testid': testid },
    h('th', { scope: 'row' }, what,
      h('div', { class: 'muted small' }, `${plural(figures.demos, 'demo')}, ${figures.good} good`
        + (figures.groups > 1 ? `, ${figures.groups} folds` : '') + `; precision of the ${cut} of each`
        + (figures.groups > 1 ? ' fold' : '') + (figures.note ? `; ${figures.note}` : ''))),
    h('td', { class: 'num' }, figureText(figures.roc_auc)),
    h('td', { class: 'num' }, figureText(figures.precision_at_k)));
}

/** What makes the ranking checkable: what the score is, its agreement with labels and masks, a histogram. */
function checksCard(job, ranking, histogram) {
  const checks = ranking.checks;
  const folds = checks?.labels_folds;
  const labelsWhat = folds ? `Your labels (${folds}-fold cross-validation)` : 'Your labels';
  return h('section', { class: 'card ranking-checks', 'aria-labelledby': 'checks-title', 'data-testid': 'ranking-checks' },
    h('h2', { id: 'checks-title' }, 'Can this ranking be trusted?'),
    ranking.score_meaning ? h('p', { class: 'score-meaning', 'data-testid': 'score-meaning' }, ranking.score_meaning) : null,
    h('div', { class: 'checks-grid' },
      checks
        ? h('div', {},
          h('table', { class: 'data-table compact agreement', 'aria-label': 'Agreement', 'data-testid': 'agreement' },
            h('thead', {}, h('tr', {}, h('th', { scope: 'col' }, 'Compared with'),
              h('th', { scope: 'col', class: 'num', title: 'good against okay and bad; 0.5 is chance, 1 a perfect order' }, 'ROC-AUC'),
              h('th', { scope: 'col', class: 'num', title: 'share of good demos at the cut' }, 'Precision at the cut'))),
            h('tbody', {},
              agreementRow(labelsWhat, checks.labels, checks.labels_note, 'agreement-labels'),
              agreementRow("The file's quality masks", checks.masks, checks.masks_note, 'agreement-masks'))),
          h('p', { class: 'muted small' },
            `In brackets: ${Math.round((checks.labels?.interval || checks.masks?.interval || 0.95) * 100)} % bootstrap intervals. `,
            'The cut is the share of demos the top-K box starts at. ',
            checks.seconds ? `The cross-validation added ${checks.seconds.toFixed(1)} s to the job. ` : '',
            'docs/agreement.md in the repository says how they are measured.'))
        : h('p', { class: 'muted' }, 'This ranking was made before agreement was measured.'),
      histogram ? histogram.element : null));
}

/** Which demos a rule picks, from every ranked demo's score (the count shown beside the control). */
function selectedNames(all, rule) {
  if (rule.top_k !== undefined) return new Set(all.slice(0, rule.top_k).map((d) => d.demo));
  return new Set(all.filter((d) => d.score >= rule.min_score).map((d) => d.demo));
}

class Results {
  constructor(job, ranking, all, dataset, initialDemo, rerunSlot) {
    this.job = job;
    this.ranking = ranking; // the first page, with the ranking's scale, default cut and checks
    this.columns = columns(job);
    this.dataset = dataset;
    this.all = all; // every ranked demo, best first: for the selection count
    this.total = ranking.total;
    this.items = ranking.items;
    this.offset = 0;
    this.sort = 'rank';
    this.current = initialDemo;
    this.stops = [];
    this.demoView = new DemoView(dataset, { onError: (err) => showError(err) });
    this.head = new SortHeader(this.columns, (key) => {
      this.sort = nextSort(this.sort, key);
      this.load(0);
    }, { leading: [h('th', { scope: 'col', class: 'sel-col' }, h('span', { class: 'visually-hidden' }, 'In selection'))] });
    this.tableBody = h('tbody');
    this.pager = h('div', { class: 'pager' });
    this.detail = h('section', { class: 'card demo-panel', 'aria-labelledby': 'ranked-demo-title' },
      h('p', { class: 'muted' }, 'Choose a demo to see its segment score timeline.'));

    // The median score to start from: about half the ranking, whatever the scale or sign of the scores.
    const median = all.length ? all[Math.floor((all.length - 1) / 2)].score : 0;
    // The top K starts at the ranking's default cut (the GMM's good count, or the labels' share of good).
    const startK = ranking.default_top_k || Math.min(50, Math.max(all.length, 1));
    this.topK = h('input', { id: 'sel-topk', type: 'number', min: 1, step: 1, value: Math.min(startK, Math.max(all.length, 1)), 'aria-label': 'Top K' });
    this.minScore = h('input', { id: 'sel-min', type: 'number', step: 'any', value: formatScore(median), 'aria-label': 'Minimum score' });
    this.ruleTopK = h('input', { type: 'radio', name: 'rule', value: 'top_k', checked: true, 'aria-label': 'Select the top K' });
    this.ruleMin = h('input', { type: 'radio', name: 'rule', value: 'min_score', 'aria-label': 'Select by minimum score' });
    this.selectionText = h('span', { class: 'selection-count', role: 'status', 'data-testid': 'selection-count' });
    for (const input of [this.topK, this.minScore, this.ruleTopK, this.ruleMin]) {
      input.addEventListener('input', () => this.selectionChanged());
    }
    this.topK.addEventListener('focus', () => { this.ruleTopK.checked = true; this.selectionChanged(); });
    this.minScore.addEventListener('focus', () => { this.ruleMin.checked = true; this.selectionChanged(); });

    this.exports = exportPanel(job.id, () => this.selection());
    this.rerun = rankingRecording(job.id);
    rerunSlot.replaceChildren(this.rerun.element);
    this.stops.push(() => this.exports.stop(), () => this.rerun.stop());

    this.histogram = all.length > 1 ? new ScoreHistogram({
      values: all.map((d) => ({ demo: d.demo, value: d.score })),
      title: `Scores of the ${plural(all.length, 'ranked demo')}`,
      xTitle: 'score',
      label: `histogram of the scores of ${all.length} ranked demos`,
    }) : null;
    this.stops.push(() => this.histogram?.destroy());

    // {demo: reason}: demos whose observations hold NaN or infinite values are left out, not ranked.
    const skipped = Object.entries(job.metrics?.skipped_demos || {});
    this.element = h('div', { class: 'results' },
      checksCard(job, ranking, this.histogram),
      h('div', { class: 'split results-split' },
        h('section', { class: 'card ranking', 'aria-labelledby': 'ranking-title' },
          h('h2', { id: 'ranking-title' }, `Ranking of ${plural(this.total, 'demo')}`),
          skipped.length
            ? h('p', { class: 'muted small', 'data-testid': 'skipped' },
              `Left out (not ranked): ${skipped.map(([d, why]) => `${d}, ${why}`).join('; ')}`)
            : null,
          h('fieldset', { class: 'selection' }, h('legend', {}, 'Select for export'),
            h('label', { class: 'check' }, this.ruleTopK, 'top'), this.topK,
            h('label', { class: 'check' }, this.ruleMin, 'score ≥'), this.minScore,
            this.selectionText),
          h('div', { class: 'table-wrap scroll' },
            h('table', { class: 'data-table compact', 'aria-label': 'Ranking' }, this.head.element, this.tableBody)),
          this.pager),
        h('div', { class: 'stack' }, this.detail, this.exports.element)));
    this.selectionChanged();
    this.renderTable();
    if (this.current) this.select(this.current);
  }

  selection() {
    if (this.ruleMin.checked) {
      const value = Number(this.minScore.value);
      return { rule: { min_score: Number.isFinite(value) ? value : 0 } };
    }
    const k = Math.max(1, Math.floor(Number(this.topK.value) || 1));
    return { rule: { top_k: k } };
  }

  selectionChanged() {
    const { rule } = this.selection();
    this.selected = selectedNames(this.all, rule);
    const n = this.selected.size;
    this.selectionText.textContent = `selects ${plural(n, 'demo')} of ${this.all.length}`;
    this.markHistogram(rule);
    this.exports.refresh(n);
    for (const row of this.tableBody.querySelectorAll('tr[data-demo]')) {
      const on = this.selected.has(row.dataset.demo);
      row.classList.toggle('in-selection', on);
      row.querySelector('.sel-mark').textContent = on ? '✓' : '';
    }
  }

  /** The histogram's marks: where the selection cuts, and the GMM's boundaries where the score is in their units. */
  markHistogram(rule) {
    if (!this.histogram) return;
    const marks = [];
    if (rule.top_k !== undefined) {
      const last = this.all[Math.min(rule.top_k, this.all.length) - 1];
      if (last) marks.push({ at: last.score, label: `cut: top ${Math.min(rule.top_k, this.all.length)}`, kind: 'cut' });
    } else {
      marks.push({ at: rule.min_score, label: `cut: score ≥ ${formatScore(rule.min_score)}`, kind: 'cut' });
    }
    if (this.ranking.score_in_critic_units) {
      for (const b of this.ranking.scale?.boundaries || []) {
        marks.push({ at: b.at, label: `GMM ${b.below} | ${b.above}`, kind: 'boundary' });
      }
    }
    this.histogram.setSelected(this.selected);
    this.histogram.setMarks(marks);
  }

  async load(offset) {
    try {
      const page = await api(`/jobs/${this.job.id}/ranking`, { query: { offset, limit: PAGE_SIZE, sort: this.sort } });
      this.offset = offset;
      this.items = page.items;
      this.total = page.total;
      this.renderTable();
    } catch (err) {
      showError(err, 'Could not load the ranking');
    }
  }

  renderTable() {
    this.head.show(this.sort);
    setChildren(this.tableBody, this.items.map((d) => {
      const on = this.selected?.has(d.demo);
      return h('tr', {
        'data-demo': d.demo,
        class: [on ? 'in-selection' : '', d.demo === this.current ? 'selected' : ''].join(' ').trim() || null,
        'aria-selected': String(d.demo === this.current),
        onclick: () => this.select(d.demo),
      },
      h('td', { class: 'sel-mark', 'aria-label': on ? 'in selection' : null }, on ? '✓' : ''),
      h('td', { class: 'num' }, d.rank),
      h('td', {}, h('button', { type: 'button', class: 'link', onclick: (e) => { e.stopPropagation(); this.select(d.demo); } }, d.demo)),
      h('td', { class: 'num' }, formatScore(d.score)),
      this.columns.some((c) => c.key === 'fraction_good')
        ? h('td', { class: 'num' }, d.fraction_good === null ? '—' : percent(d.fraction_good)) : null,
      h('td', {}, d.predicted_label ? labelChip(d.predicted_label) : '—'),
      h('td', {}, d.label ? labelChip(d.label) : h('span', { class: 'muted', title: 'unlabeled' }, '—')),
      h('td', { class: 'small' }, d.source || '—'));
    }));
    const last = Math.min(this.offset + this.items.length, this.total);
    setChildren(this.pager,
      h('button', { type: 'button', disabled: this.offset === 0, onclick: () => this.load(Math.max(0, this.offset - PAGE_SIZE)) }, '← Previous page'),
      h('span', {}, this.total ? `${this.offset + 1}–${last} of ${this.total}` : 'nothing ranked'),
      h('button', { type: 'button', disabled: last >= this.total, onclick: () => this.load(this.offset + PAGE_SIZE) }, 'Next page →'));
  }

  async select(demo) {
    this.current = demo;
    replaceHash(`#/jobs/${this.job.id}/demos/${encodeURIComponent(demo)}`);
    for (const row of this.tableBody.querySelectorAll('tr[data-demo]')) {
      const on = row.dataset.demo === demo;
      row.classList.toggle('selected', on);
      row.setAttribute('aria-selected', String(on));
      if (on) scrollRowIntoView(row);
    }
    this.demoRerun?.stop();
    let timeline;
    try {
      timeline = await api(`/jobs/${this.job.id}/demos/${encodeURIComponent(demo)}/segments`);
    } catch (err) {
      if (this.current !== demo) return;
      setChildren(this.detail, h('p', { class: 'error-text', role: 'alert' }, `Could not load the timeline of ${demo}: ${err.message}`));
      showError(err);
      return;
    }
    if (this.current !== demo) return;
    const ranked = this.items.find((d) => d.demo === demo) || this.all.find((d) => d.demo === demo) || {};
    this.demoRerun = demoRecording(this.job.id, demo);
    setChildren(this.detail,
      h('div', { class: 'demo-head' },
        h('h2', { id: 'ranked-demo-title' }, `${demo} · rank ${timeline.rank}`),
        this.demoRerun.element),
      h('p', { class: 'muted verdict' }, `score ${formatScore(timeline.score)} · `,
        timeline.fraction_good === null ? '' : `${percent(timeline.fraction_good)} of ${plural(timeline.segments.length, 'segment')} good · `,
        'predicted ',
        timeline.predicted_label ? labelChip(timeline.predicted_label) : '—', ' · human ', labelChip(ranked.label)),
      this.demoView.element);
    // Every demo of the ranking on the ranking's one scale, not zoomed to its own scores.
    this.demoView.show(demo, { length: timeline.length, segments: withScale(timeline.segments, timeline.scale || this.ranking.scale) });
  }

  destroy() {
    for (const stop of this.stops) stop();
    this.demoRerun?.stop();
    this.demoView.destroy();
  }
}

function jobFacts(job) {
  const config = job.config || {};
  const facts = [
    ['Kind', job.kind], ['Method', job.method], ['Scope', job.scope],
    ['Labels', job.label_counts ? Object.entries(job.label_counts).map(([l, n]) => `${n} ${l}`).join(', ') : null],
    ['Demos to rank', job.demos_to_rank], ['Started by', job.created_by], ['Created', formatDate(job.created_at)],
    ['Finished', job.finished_at ? formatDate(job.finished_at) : null],
    ['Steps', job.kind === 'train' && config.critic_steps !== undefined
      ? `${config.contrastive_steps} contrastive, ${config.critic_steps} critic, seed ${config.seed}` : null],
  ].filter(([, v]) => v !== null && v !== undefined);
  return h('dl', { class: 'facts' }, facts.map(([k, v]) => [h('dt', {}, k), h('dd', {}, String(v))]));
}

export async function jobView(outlet, { id, demo }) {
  const wrapper = h('div', { class: 'page page-wide' }, h('p', { class: 'muted', role: 'status' }, 'Loading the job…'));
  outlet.append(wrapper);
  let job;
  try {
    job = await api(`/jobs/${id}`);
  } catch (err) {
    setChildren(wrapper, h('p', { class: 'error-text', role: 'alert' }, `Could not open job ${id}: ${err.message}`));
    showError(err);
    return undefined;
  }
  let dataset = null;
  // A sample job reads no dataset (it makes one, named in its metrics once it has).
  const datasetId = job.target_dataset_id || job.dataset_id || job.metrics?.dataset_id;
  if (datasetId) {
    try {
      dataset = await api(`/datasets/${datasetId}`);
    } catch (err) {
      showError(err, 'Could not load the ranked dataset');
    }
  }
  const stops = [];
  const statusBox = h('span', { 'data-testid': 'job-status' }, statusChip(job.status));
  const progressBox = h('div', { class: 'progress-box' });
  const cancel = h('button', {
    type: 'button', class: 'danger',
    onclick: async () => { cancel.disabled = true; if (!(await cancelJob(job))) cancel.disabled = false; },
  }, 'Cancel job');
  const resultsBox = h('div');
  const details = h('details', { class: 'facts-box', open: job.status !== 'succeeded' }, h('summary', {}, 'Details'), jobFacts(job));
  const rerunSlot = h('div', { class: 'title-end' });
  const title = `Job #${job.id}${job.method ? ` · ${job.method}` : ''} · ${job.kind}`;

  const showState = (state) => {
    job = { ...job, ...state };
    setChildren(statusBox, statusChip(job.status));
    setChildren(progressBox, FINISHED.has(job.status) && job.status === 'succeeded' ? null : progressView(job));
    cancel.hidden = !(isAdmin() && ACTIVE.has(job.status));
  };

  const showResults = async () => {
    if (!['train', 'score'].includes(job.kind)) {
      if (job.kind === 'export') {
        setChildren(resultsBox, h('p', {}, h('a', { href: `#/jobs/${job.parent_job_id}` }, `This export's ranking: job #${job.parent_job_id}`)));
      }
      return;
    }
    setChildren(resultsBox, h('p', { class: 'muted', role: 'status' }, 'Loading the ranking…'));
    try {
      const [ranking, all] = await Promise.all([
        api(`/jobs/${job.id}/ranking`, { query: { limit: PAGE_SIZE } }),
        fetchAll(`/jobs/${job.id}/ranking`, { sort: 'rank' }),
      ]);
      if (!dataset) throw new Error('the ranked dataset could not be loaded');
      const results = new Results(job, ranking, all.items, dataset, demo, rerunSlot);
      stops.push(() => results.destroy());
      setChildren(resultsBox, results.element);
    } catch (err) {
      setChildren(resultsBox, h('p', { class: 'error-text', role: 'alert' }, `Could not load the ranking: ${err.message}`));
      showError(err);
    }
  };

  const trainedOn = job.dataset_id ?? datasetId; // the dataset the job read (or, a sample job, made)
  const datasetCrumb = !trainedOn ? [] : [dataset
    ? h('a', { href: `#/datasets/${trainedOn}/train` }, dataset.id === trainedOn ? dataset.name : `dataset ${trainedOn}`)
    : `dataset ${trainedOn}`, ' / '];
  setChildren(wrapper,
    h('header', { class: 'page-head' },
      h('nav', { class: 'crumbs', 'aria-label': 'Breadcrumb' },
        h('a', { href: '#/datasets' }, 'Datasets'), ' / ',
        ...datasetCrumb),
      h('div', { class: 'title-line' }, h('h1', {}, title), statusBox, cancel, rerunSlot),
      // Open while the job runs (what it trains on is all there is to see yet); folded over a ranking.
      details),
    progressBox,
    resultsBox);
  showState(job);

  if (ACTIVE.has(job.status)) {
    stops.push(watchJob(job.id, {
      onState: showState,
      onEnd: async (state) => {
        showState(state);
        if (state.status === 'succeeded') {
          job = await api(`/jobs/${job.id}`).catch(() => job);
          details.open = false;
          setChildren(details, h('summary', {}, 'Details'), jobFacts(job));
          showResults();
        } else if (state.status === 'failed') {
          showError(new Error(state.error || 'the job failed'), `Job ${job.id} failed`);
        }
      },
      onError: (err) => showError(err),
    }));
  } else if (job.status === 'succeeded') {
    await showResults();
  }
  return () => stops.forEach((stop) => stop());
}
