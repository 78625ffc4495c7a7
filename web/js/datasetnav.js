// The head of a dataset's pages: its name and facts, and tabs between labeling and training.

import { h, plural } from './dom.js';

export function datasetHeader(dataset, active) {
  const tab = (key, href, text) => h('a', {
    href, class: `tab${active === key ? ' active' : ''}`, 'aria-current': active === key ? 'page' : null,
  }, text);
  return h('header', { class: 'page-head' },
    h('nav', { class: 'crumbs', 'aria-label': 'Breadcrumb' }, h('a', { href: '#/datasets' }, 'Datasets'), ' / '),
    h('div', { class: 'title-line' },
      h('h1', {}, dataset.name),
      h('span', { class: 'muted' },
        [dataset.env_name, plural(dataset.num_demos, 'demo'), `${dataset.total_steps.toLocaleString()} steps`,
          dataset.sources.length ? plural(dataset.sources.length, 'source') : null].filter(Boolean).join(' · '))),
    h('nav', { class: 'tabs', 'aria-label': 'Dataset pages' },
      tab('label', `#/datasets/${dataset.id}`, 'Label demos'),
      tab('train', `#/datasets/${dataset.id}/train`, 'Train and rank')));
}
