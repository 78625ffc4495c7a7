// Label progress: how many demos are good / okay / bad / unlabeled, as a stacked bar with the numbers.

import { h, percent } from './dom.js';

const LEVELS = ['good', 'okay', 'bad'];

/** counts: GET /datasets/{id}/label-counts → {good, okay, bad, unlabeled, total}. */
export function labelBar(counts, { compact = false } = {}) {
  const total = counts.total || 0;
  const labeled = total - counts.unlabeled;
  const bar = h('div', {
    class: 'label-bar',
    role: 'img',
    'aria-label': `${labeled} of ${total} labeled: ${counts.good} good, ${counts.okay} okay, ${counts.bad} bad`,
  }, LEVELS.map((level) => h('span', {
    class: `seg seg-${level}`,
    style: { width: total ? `${(counts[level] / total) * 100}%` : '0' },
  })));
  const numbers = h('div', { class: 'label-numbers' },
    LEVELS.map((level) => h('span', { class: `count count-${level}`, 'data-level': level },
      h('span', { class: `dot dot-${level}` }), `${counts[level]} ${level}`)),
    h('span', { class: 'count count-unlabeled', 'data-level': 'unlabeled' }, `${counts.unlabeled} unlabeled`),
    compact ? null : h('span', { class: 'count' }, `${labeled} of ${total} labeled (${total ? percent(labeled / total) : '0%'})`));
  return h('div', { class: `label-progress${compact ? ' compact' : ''}` }, bar, numbers);
}
