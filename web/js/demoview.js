// One demo's data: its video (rendered from the stored states, or the image obs) above plots of the chosen
// observation channels over time, the frames of its image obs where the file has any, and (on a ranking) its
// segment score timeline under the channels, all on one frame axis with one cursor: the video's playhead, the
// slider and the plots' cursor move together whichever of them moves. A second demo's video can play beside
// it for comparison (compare.js). Used by the labeling page and the results page.

import { api, apiUrl, probe, withToken } from './api.js';
import { CompareView } from './compare.js';
import { DemoVideo } from './demovideo.js';
import { h, setChildren } from './dom.js';
import { LinePlot, SegmentPlot } from './plots.js';

const CHANNELS_KEY = 'discern.channels';
const PREFERRED = ['obs/robot0_eef_pos', 'obs/robot0_gripper_qpos', 'actions'];
const MAX_PLOT_STEPS = 1500; // more points than pixels only slows drawing
const PLOT_HEIGHT = { min: 110, max: 240 }; // each plot's share of the window's height, within these

/** A plot's height: taller on a tall window, so plots use the room a large screen gives (CSS px). */
function plotHeight(count) {
  const room = window.innerHeight - 420; // the header, the labels' bar and the video take the rest
  const each = Math.floor(room / Math.max(count, 2));
  return Math.min(Math.max(each, PLOT_HEIGHT.min), PLOT_HEIGHT.max);
}

/** Keys /trajectory can plot as lines: the actions and every low-dimensional observation. */
export function plottableKeys(dataset) {
  const keys = ['actions'];
  for (const [key, info] of Object.entries(dataset.obs_keys)) {
    if (info.shape.length <= 1) keys.push(`obs/${key}`);
  }
  return keys;
}

/**
 * Image observations (robomimic's `*_image`), which the API serves as JPEG frames: uint8, height × width
 * grey or × 1 or 3 channels (the server's rule, server/demos/service.py `image_keys`).
 */
export function imageKeys(dataset) {
  return Object.entries(dataset.obs_keys)
    .filter(([, { shape, dtype }]) => dtype === 'uint8'
      && (shape.length === 2 || (shape.length === 3 && [1, 3].includes(shape[2]))))
    .map(([key]) => key);
}

function dimensionNames(key, width) {
  if (width === 3) return ['x', 'y', 'z'];
  if (width === 4 && key.endsWith('_quat')) return ['x', 'y', 'z', 'w'];
  return null;
}

function savedChannels(available) {
  let saved = [];
  try {
    saved = JSON.parse(localStorage.getItem(CHANNELS_KEY) || '[]');
  } catch {
    saved = [];
  }
  const chosen = saved.filter((k) => available.includes(k));
  if (chosen.length) return chosen;
  const preferred = PREFERRED.filter((k) => available.includes(k));
  return preferred.length ? preferred : available.slice(0, 2);
}

export class DemoView {
  /** dataset: GET /datasets/{id}; onError(err) reports a failed request. */
  constructor(dataset, { onError }) {
    this.dataset = dataset;
    this.onError = onError;
    this.available = plottableKeys(dataset);
    this.channels = savedChannels(this.available);
    this.images = imageKeys(dataset);
    this.imageKey = this.images[0] || null;
    this.plots = [];
    this.frame = { shown: null, loading: false, wanted: null }; // the JPEG frame under the cursor
    this.request = null;
    this.demo = null;
    this.segments = null;
    this.length = 0;

    this.chooser = h('fieldset', { class: 'channels' },
      h('legend', {}, 'Channels'),
      this.available.map((key) => h('label', { class: 'check' },
        h('input', {
          type: 'checkbox', value: key, checked: this.channels.includes(key),
          onchange: () => this.chooseChannels(),
        }),
        key.replace(/^obs\//, ''))));
    this.plotArea = h('div', { class: 'plot-stack' });
    this.frameImage = h('img', { class: 'frame', alt: 'camera frame', hidden: true });
    this.frameImage.addEventListener('load', () => this.frameLoaded());
    this.frameImage.addEventListener('error', () => this.frameFailed());
    this.frameCaption = h('div', { class: 'frame-caption' });
    this.slider = h('input', {
      type: 'range', min: 0, max: 0, value: 0, 'aria-label': 'Frame',
      oninput: () => this.setCursor(Number(this.slider.value)),
    });
    const imageChooser = this.images.length > 1
      ? h('select', {
        'aria-label': 'Camera',
        onchange: (e) => {
          this.imageKey = e.target.value;
          this.showFrame(Number(this.slider.value));
        },
      },
        this.images.map((key) => h('option', { value: key }, key)))
      : null;
    this.frameBox = h('div', { class: 'frames', hidden: !this.images.length },
      this.images.length
        ? [h('div', { class: 'frame-head' }, h('span', {}, 'Frames'), imageChooser), this.frameImage, this.frameCaption]
        : null);
    this.video = new DemoVideo(dataset, { onFrame: (step) => this.setCursor(step, { from: 'video' }) });
    this.compare = new CompareView(dataset);
    this.video.video.addEventListener('play', () => this.compare.follow(this.video.currentStep() ?? 0, true));
    this.video.video.addEventListener('pause', () => this.compare.follow(this.video.currentStep() ?? 0, false));
    this.element = h('div', { class: 'demo-view-box' }, h('div', { class: 'demo-view' },
      h('div', { class: 'demo-view-main' },
        h('div', { class: 'video-row' }, this.video.element, this.compare.element),
        this.plotArea,
        h('label', { class: 'slider' }, h('span', {}, 'Frame'), this.slider)),
      h('aside', { class: 'demo-view-side' }, this.frameBox, this.chooser)));
    this.onResize = () => this.resizePlots();
    window.addEventListener('resize', this.onResize);
  }

  /** Plots grow with the window's height (plots.js draws `plot.height` CSS px tall). */
  resizePlots() {
    const height = plotHeight(this.plots.length);
    for (const plot of this.plots) {
      if (plot.height === height) continue;
      plot.height = height;
      plot.draw();
    }
  }

  chooseChannels() {
    this.channels = [...this.chooser.querySelectorAll('input:checked')].map((input) => input.value);
    localStorage.setItem(CHANNELS_KEY, JSON.stringify(this.channels));
    if (this.demo) this.show(this.demo, { length: this.length, segments: this.segments });
  }

  /** Load and draw demo `name` (length: its number of steps); segments: its score timeline, if ranked. */
  async show(name, { length, segments = null }) {
    this.request?.abort();
    const request = new AbortController();
    this.request = request;
    const sameDemo = this.demo === name;
    this.demo = name;
    this.length = length;
    this.segments = segments;
    this.slider.max = String(Math.max(length - 1, 0));
    if (!sameDemo) this.slider.value = '0';
    this.showFrame(Number(this.slider.value));
    if (!sameDemo) this.video.show(name);
    setChildren(this.plotArea, h('p', { class: 'muted', role: 'status' }, `Loading ${name}…`));
    try {
      const plots = [];
      if (this.channels.length) {
        const trajectory = await api(`/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}/trajectory`, {
          query: { keys: this.channels.join(','), stride: Math.max(1, Math.ceil(length / MAX_PLOT_STEPS)) },
          signal: request.signal,
        });
        const xDomain = [0, Math.max(length - 1, 1)];
        for (const key of this.channels) {
          const array = trajectory.arrays[key];
          if (!array) continue;
          const width = array.shape.length > 1 ? array.shape[1] : 1;
          plots.push(new LinePlot({
            title: key.replace(/^obs\//, ''), steps: trajectory.steps, rows: array.data,
            names: dimensionNames(key, width), xDomain,
          }));
        }
      }
      if (segments) plots.push(new SegmentPlot({ segments, length }));
      if (request.signal.aborted) return;
      this.replacePlots(plots);
      if (!this.channels.length && !segments) {
        setChildren(this.plotArea, h('p', { class: 'muted' }, 'Choose channels to plot.'));
      }
      this.setCursor(Number(this.slider.value));
    } catch (err) {
      if (err.name === 'AbortError') return;
      setChildren(this.plotArea, h('p', { class: 'error-text', role: 'alert' }, `Could not load ${name}: ${err.message}`));
      this.onError(err);
    }
  }

  replacePlots(plots) {
    for (const plot of this.plots) plot.destroy();
    this.plots = plots;
    setChildren(this.plotArea, plots.map((p) => p.element));
    const height = plotHeight(plots.length);
    for (const plot of plots) {
      plot.height = height;
      plot.onHover = (frame) => this.setCursor(frame);
      plot.draw();
    }
  }

  /**
   * Put every view at step `frame`: the plots' cursor, the slider, the image frame and the video's playhead
   * (`from: 'video'` when the video moved it, so it is not sought back). The compared video follows.
   */
  setCursor(frame, { from = null } = {}) {
    this.slider.value = String(frame);
    for (const plot of this.plots) plot.setCursor(frame);
    this.showFrame(frame);
    if (from !== 'video') this.video.seek(frame);
    this.compare.follow(frame, from === 'video' && !this.video.video.paused);
  }

  /**
   * The image at step `frame`, one JPEG per step from the API (cached by the browser). At most one is loading:
   * while the cursor sweeps, only the latest step asked for is fetched next.
   */
  showFrame(frame) {
    if (!this.imageKey || !this.demo) return;
    this.frame.wanted = { demo: this.demo, key: this.imageKey, step: Math.min(Math.max(frame, 0), Math.max(this.length - 1, 0)) };
    if (!this.frame.loading) this.loadWantedFrame();
  }

  loadWantedFrame() {
    const wanted = this.frame.wanted;
    const shown = this.frame.shown;
    if (!wanted || (shown && shown.demo === wanted.demo && shown.key === wanted.key && shown.step === wanted.step)) return;
    this.frame.loading = wanted;
    const path = `/datasets/${this.dataset.id}/demos/${encodeURIComponent(wanted.demo)}/frames/${encodeURIComponent(wanted.key)}/${wanted.step}`;
    this.frame.path = path;
    this.frameImage.src = withToken(apiUrl(path));
  }

  frameLoaded() {
    const loaded = this.frame.loading;
    this.frame.loading = false;
    if (!loaded) return;
    this.frame.shown = loaded;
    this.frameImage.hidden = false;
    this.frameImage.alt = `${loaded.key} at step ${loaded.step} of ${loaded.demo}`;
    this.frameCaption.textContent = `${loaded.key}, frame ${loaded.step} of ${this.length}`;
    this.loadWantedFrame();
  }

  async frameFailed() {
    const failed = this.frame.loading;
    this.frame.loading = false;
    if (!failed) return;
    // An <img> gets no error text; ask again with fetch for the server's message.
    this.frameImage.hidden = true;
    const answer = await probe(this.frame.path);
    this.frameCaption.textContent = `No frame ${failed.step}: ${answer.message || 'the image did not load'}`;
    const wanted = this.frame.wanted;
    if (wanted && (wanted.demo !== failed.demo || wanted.key !== failed.key || wanted.step !== failed.step)) {
      this.loadWantedFrame();
    }
  }

  destroy() {
    this.request?.abort();
    window.removeEventListener('resize', this.onResize);
    this.video.destroy();
    this.compare.destroy();
    for (const plot of this.plots) plot.destroy();
  }
}
