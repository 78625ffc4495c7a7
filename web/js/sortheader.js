// A table head whose sort buttons are drawn once and then only marked. Redrawing them with the rows lost
// clicks: the browser fires a click only when the mouse goes down and up on one element, and a page that
// answers between the two (a filter's reload, a slow sort) had replaced the button by then.
import { h } from './dom.js';

export class SortHeader {
  /**
   * columns: { key, title, num, help }; a column without a key is a plain heading.
   * onSort(key) is called with the clicked column's key; leading cells go before the columns.
   */
  constructor(columns, onSort, { leading = [] } = {}) {
    this.cells = new Map();
    const heading = (c) => {
      const th = h('th', { scope: 'col', class: c.num ? 'num' : null, title: c.help || null });
      if (!c.key) {
        th.append(c.title);
        return th;
      }
      const arrow = h('span', { 'aria-hidden': 'true' });
      th.append(h('button', { type: 'button', class: 'sort', onclick: () => onSort(c.key) }, c.title, arrow));
      this.cells.set(c.key, { th, arrow });
      return th;
    };
    this.element = h('thead', {}, h('tr', {}, leading, columns.map(heading)));
  }

  /** Mark the column the rows are sorted by: 'key' ascending, '-key' descending, '' or null none. */
  show(sort) {
    const [desc, key] = sort && sort.startsWith('-') ? [true, sort.slice(1)] : [false, sort || null];
    for (const [column, { th, arrow }] of this.cells) {
      const on = column === key;
      th.setAttribute('aria-sort', on ? (desc ? 'descending' : 'ascending') : 'none');
      arrow.textContent = on ? (desc ? ' ▼' : ' ▲') : '';
    }
  }
}

/** The sort a click on column key asks for, from the sort as it is now: a second click turns the order round. */
export function nextSort(current, key) {
  return current === key ? `-${key}` : key;
}
