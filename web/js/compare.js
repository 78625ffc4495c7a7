// A second demo's video beside the first, for comparison: "Compare with…" picks it, and it follows the first
// one's playhead step for step (it plays, pauses and seeks with it; past its own end it holds its last frame).

import { api } from './api.js';
import { h } from './dom.js';
import { DemoVideo } from './demovideo.js';

const PAGE = 1000; // the API's largest page: names to pick from; a longer dataset's others can be typed

export class CompareView {
  constructor(dataset) {
    this.dataset = dataset;
    this.player = new DemoVideo(dataset, { label: 'Compared video', testid: 'compare-video' });
    this.names = null;
    this.options = h('datalist', { id: `compare-demos-${dataset.id}` });
    this.input = h('input', {
      type: 'text', list: this.options.id, placeholder: 'demo name', 'aria-label': 'Compare with demo',
      'data-testid': 'compare-input', size: 10,
      onfocus: () => this.loadNames(),
      onkeydown: (event) => {
        event.stopPropagation(); // typed letters are a name here, not the labeling shortcuts
        if (event.key === 'Enter') this.choose(this.input.value.trim());
        if (event.key === 'Escape') this.input.blur();
      },
      onchange: () => this.choose(this.input.value.trim()),
    });
    this.closeButton = h('button', {
      type: 'button', class: 'quiet', hidden: true, 'aria-label': 'Stop comparing', onclick: () => this.close(),
    }, '×');
    this.title = h('span', { class: 'compare-title' });
    this.player.element.hidden = true;
    this.element = h('div', { class: 'compare', 'data-testid': 'compare' },
      h('div', { class: 'compare-head' },
        h('label', { class: 'inline small' }, h('span', {}, 'Compare with…'), this.input), this.options,
        this.title, this.closeButton),
      this.player.element);
  }

  get active() {
    return Boolean(this.player.demo) && !this.player.element.hidden;
  }

  async loadNames() {
    if (this.names) return;
    this.names = [];
    try {
      const page = await api(`/datasets/${this.dataset.id}/demos`, { query: { limit: PAGE } });
      this.names = page.items.map((d) => d.name);
      this.options.replaceChildren(...this.names.map((name) => h('option', { value: name })));
    } catch {
      this.names = null; // asked again on the next focus; a typed name still works
    }
  }

  choose(name) {
    if (!name || name === this.player.demo) return;
    this.player.element.hidden = false;
    this.closeButton.hidden = false;
    this.title.textContent = name;
    this.player.show(name);
    this.input.blur();
  }

  close() {
    this.player.destroy();
    this.player.demo = null;
    this.player.element.hidden = true;
    this.closeButton.hidden = true;
    this.title.textContent = '';
    this.input.value = '';
  }

  /** Follow the first video: at `step`, playing or not. */
  follow(step, playing) {
    if (!this.active || !this.player.info) return;
    const { video } = this.player;
    const last = this.player.info.length - 1;
    if (step > last) {
      if (!video.paused) video.pause();
      this.player.seek(last);
      return;
    }
    const drift = Math.abs((this.player.currentStep() ?? 0) - step);
    if (!playing || drift > 2 * this.player.info.stride) this.player.seek(step);
    if (playing && video.paused) video.play().catch(() => {});
    if (!playing && !video.paused) video.pause();
  }

  destroy() {
    this.player.destroy();
  }
}
