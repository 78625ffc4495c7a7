// Hand-drawn canvas plots over a demo's frame axis. Every plot of one demo shares the same x domain and the
// same left/right margins, so stacked plots (channels above, the segment score timeline below) line up frame
// for frame, and one cursor moves across all of them.

import { h } from './dom.js';

export const MARGIN = { left: 60, right: 16, top: 10, bottom: 24 };
const SERIES_COLOURS = 8;

let probe = null;

/**
 * A colour variable resolved to rgb(): the variables are light-dark() pairs, which a canvas cannot parse,
 * so a hidden element's computed colour does the resolving for the current theme.
 */
function cssVar(name) {
  if (!probe) {
    probe = h('span', { 'aria-hidden': 'true', style: { display: 'none' } });
    document.body.append(probe);
  }
  probe.style.color = `var(${name})`;
  return getComputedStyle(probe).color;
}

/** About `count` round tick values covering [lo, hi]. */
export function niceTicks(lo, hi, count = 5) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  if (hi === lo) return [lo];
  const raw = (hi - lo) / count;
  const magnitude = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * magnitude).find((s) => s >= raw) || raw;
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) ticks.push(Number(t.toFixed(10)));
  return ticks;
}

function formatTick(value) {
  if (value === 0) return '0';
  const abs = Math.abs(value);
  if (abs >= 1000 || abs < 0.01) return value.toExponential(1);
  return String(Number(value.toPrecision(3)));
}

/**
 * The shared frame: a <figure> with a title, a legend, a readout line and a canvas; axes, grid, resizing,
 * theme changes and the cursor. Subclasses draw their data in `drawData(ctx, scale)` and describe a frame in
 * `describe(frame)`.
 */
class Plot {
  constructor({ title, xDomain, yDomain, height = 100, legend = [], legendLabel = null, label, xTitle = null, yTitle = null }) {
    this.xDomain = xDomain;
    this.yDomain = yDomain;
    this.xTitle = xTitle;
    this.yTitle = yTitle;
    // Left and right stay MARGIN's so stacked plots line up frame for frame; an x title needs room below.
    this.margin = { ...MARGIN, bottom: xTitle ? MARGIN.bottom + 14 : MARGIN.bottom };
    this.height = height + (xTitle ? 14 : 0);
    this.cursor = null;
    this.onHover = null;
    const axes = [xTitle ? `x axis: ${xTitle}` : null, yTitle ? `y axis: ${yTitle}` : null].filter(Boolean);
    this.canvas = h('canvas', { role: 'img', 'aria-label': [label || title, ...axes].join('; ') });
    this.readout = h('div', { class: 'plot-readout', 'aria-live': 'off' }, '\u00a0');
    this.element = h(
      'figure',
      { class: 'plot' },
      h('figcaption', {},
        h('span', { class: 'plot-title' }, title),
        h('span', { class: 'legend' },
          legendLabel ? h('span', {}, `${legendLabel}:`) : null,
          legend.map(({ name, colour }) => h('span', { class: 'legend-item' },
            h('span', { class: 'swatch', style: { background: colour } }), name)))),
      this.canvas,
      this.readout,
    );
    this.canvas.addEventListener('mousemove', (event) => {
      const frame = this.frameAt(event.offsetX);
      if (frame !== null) this.onHover?.(frame);
    });
    this.resizeObserver = new ResizeObserver(() => this.draw());
    this.resizeObserver.observe(this.canvas);
    this.redraw = () => this.draw();
    window.addEventListener('themechange', this.redraw);
  }

  destroy() {
    this.resizeObserver.disconnect();
    window.removeEventListener('themechange', this.redraw);
  }

  frameAt(offsetX) {
    const width = this.canvas.clientWidth - MARGIN.left - MARGIN.right;
    const value = this.valueAt(offsetX, width);
    return value === null ? null : Math.round(value);
  }

  /** The x value under a pixel column, unrounded; null before layout. */
  valueAt(offsetX, width = this.canvas.clientWidth - MARGIN.left - MARGIN.right) {
    if (width <= 0) return null;
    const [x0, x1] = this.xDomain;
    const t = (offsetX - MARGIN.left) / width;
    return Math.min(Math.max(t, 0), 1) * (x1 - x0) + x0;
  }

  setCursor(frame) {
    this.cursor = frame;
    this.readout.textContent = frame === null ? '\u00a0' : this.describe(frame);
    this.draw();
  }

  describe(frame) {
    return `frame ${frame}`;
  }

  draw() {
    const cssWidth = this.canvas.clientWidth;
    if (!cssWidth) return; // not laid out yet; the ResizeObserver calls again
    const ratio = window.devicePixelRatio || 1;
    this.canvas.style.height = `${this.height}px`;
    this.canvas.width = Math.round(cssWidth * ratio);
    this.canvas.height = Math.round(this.height * ratio);
    const ctx = this.canvas.getContext('2d');
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, cssWidth, this.height);

    const [x0, x1] = this.xDomain;
    let [y0, y1] = this.yDomain;
    if (y0 === y1) {
      y0 -= 1;
      y1 += 1;
    }
    const plotW = cssWidth - MARGIN.left - MARGIN.right;
    const plotH = this.height - MARGIN.top - this.margin.bottom;
    const scale = {
      x: (v) => MARGIN.left + ((v - x0) / (x1 - x0 || 1)) * plotW,
      y: (v) => MARGIN.top + (1 - (v - y0) / (y1 - y0)) * plotH,
      plotW,
      plotH,
    };

    const text = cssVar('--plot-text');
    const grid = cssVar('--plot-grid');
    ctx.font = '11px system-ui, sans-serif';
    ctx.lineWidth = 1;
    ctx.strokeStyle = grid;
    ctx.fillStyle = text;
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (const tick of niceTicks(y0, y1, 4).filter((t) => !this.integerY || Number.isInteger(t))) {
      const y = Math.round(scale.y(tick)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(MARGIN.left, y);
      ctx.lineTo(MARGIN.left + plotW, y);
      ctx.stroke();
      ctx.fillText(formatTick(tick), MARGIN.left - 6, y);
    }
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    for (const tick of niceTicks(x0, x1, Math.max(2, Math.floor(plotW / 80)))) {
      const x = Math.round(scale.x(tick)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(x, MARGIN.top + plotH);
      ctx.lineTo(x, MARGIN.top + plotH + 4);
      ctx.stroke();
      ctx.fillText(formatTick(tick), x, MARGIN.top + plotH + 6);
    }
    ctx.strokeStyle = cssVar('--plot-axis');
    ctx.strokeRect(MARGIN.left + 0.5, MARGIN.top + 0.5, plotW, plotH);
    if (this.xTitle) {
      ctx.textAlign = 'center';
      ctx.textBaseline = 'bottom';
      ctx.fillText(this.xTitle, MARGIN.left + plotW / 2, this.height - 1);
    }
    if (this.yTitle) {
      ctx.save();
      ctx.translate(10, MARGIN.top + plotH / 2);
      ctx.rotate(-Math.PI / 2);
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillText(this.yTitle, 0, 0);
      ctx.restore();
    }

    ctx.save();
    ctx.beginPath();
    ctx.rect(MARGIN.left, MARGIN.top, plotW, plotH);
    ctx.clip();
    this.drawData(ctx, scale);
    ctx.restore();

    if (this.cursor !== null) {
      const x = Math.round(scale.x(this.cursor)) + 0.5;
      ctx.strokeStyle = cssVar('--plot-cursor');
      ctx.setLineDash([4, 3]);
      ctx.beginPath();
      ctx.moveTo(x, MARGIN.top);
      ctx.lineTo(x, MARGIN.top + plotH);
      ctx.stroke();
      ctx.setLineDash([]);
    }
  }

  drawData() {}
}

function extent(values) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    if (v === null || !Number.isFinite(v)) continue;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (lo === Infinity) return [0, 1];
  const pad = (hi - lo) * 0.05 || Math.abs(hi) * 0.05 || 1;
  return [lo - pad, hi + pad];
}

export function seriesColour(i) {
  return cssVar(`--series-${i % SERIES_COLOURS}`);
}

/**
 * One observation channel (or the actions) over time: one line per dimension.
 * steps: the frame of each row; rows: [[v0, v1, ...], ...] (null where the recording has NaN).
 */
export class LinePlot extends Plot {
  constructor({ title, steps, rows, names, xDomain }) {
    const width = rows.length ? (Array.isArray(rows[0]) ? rows[0].length : 1) : 0;
    const columns = Array.from({ length: width }, (_, d) => rows.map((r) => (Array.isArray(r) ? r[d] : r)));
    const legendNames = names && names.length === width ? names : columns.map((_, d) => `${d}`);
    super({
      title,
      xDomain,
      yDomain: extent(columns.flat()),
      legend: legendNames.map((name, d) => ({ name, colour: `var(--series-${d % SERIES_COLOURS})` })),
      label: `${title} over frames ${xDomain[0]} to ${xDomain[1]}`,
    });
    this.steps = steps;
    this.columns = columns;
    this.names = legendNames;
  }

  drawData(ctx, scale) {
    ctx.lineWidth = 1.5;
    this.columns.forEach((column, d) => {
      ctx.strokeStyle = seriesColour(d);
      ctx.beginPath();
      let pen = false;
      column.forEach((v, i) => {
        if (v === null || !Number.isFinite(v)) {
          pen = false; // a gap in the recording stays a gap
          return;
        }
        const x = scale.x(this.steps[i]);
        const y = scale.y(v);
        if (pen) ctx.lineTo(x, y);
        else ctx.moveTo(x, y);
        pen = true;
      });
      ctx.stroke();
    });
  }

  describe(frame) {
    let nearest = 0;
    for (let i = 0; i < this.steps.length; i += 1) {
      if (Math.abs(this.steps[i] - frame) < Math.abs(this.steps[nearest] - frame)) nearest = i;
    }
    const values = this.columns.map((c, d) => {
      const v = c[nearest];
      return `${this.names[d]} ${v === null || v === undefined ? '—' : formatTick(v)}`;
    });
    return `frame ${this.steps[nearest]}: ${values.join(', ')}`;
  }
}

/**
 * A ranking's segments carrying the ranking's scale (GET /jobs/{id}/ranking `scale`: low, high, boundaries),
 * so whatever shows the timeline draws every demo of one ranking on the same y scale.
 */
export function withScale(segments, scale) {
  return Object.assign([...segments], { scale: scale || null });
}

/** The y domain of a ranking's scale: its low and high, padded a little so the extremes are not on the frame. */
function scaleDomain(scale) {
  const pad = (scale.high - scale.low) * 0.05 || 1;
  return [scale.low - pad, scale.high + pad];
}

/**
 * L2D's segment scores as a step plot: each frame takes the critic score of the segment whose centre is
 * nearest (segments overlap: 48 frames every ~12), as the Rerun recording does; each step is coloured by the
 * GMM component its segment fell in. On a ranking's scale (`scale`, or the segments' own, see withScale) the y
 * axis is the same for every demo of the ranking and the GMM's boundaries are drawn as dashed lines; without
 * one it fits this demo's scores.
 */
export class SegmentPlot extends Plot {
  constructor({ segments, length, scale = segments.scale || null }) {
    const components = ['good', 'okay', 'bad'];
    super({
      title: 'Segment critic score',
      xDomain: [0, Math.max(length - 1, 1)],
      yDomain: scale ? scaleDomain(scale) : extent(segments.map((s) => s.critic)),
      height: 110,
      legend: components.map((c) => ({ name: c, colour: `var(--${c})` })),
      legendLabel: 'GMM component',
      label: `critic score of ${segments.length} segments over frames 0 to ${length - 1}`
        + (scale ? `, on the ranking's scale ${formatTick(scale.low)} to ${formatTick(scale.high)}` : ''),
      xTitle: 'frame',
      yTitle: 'critic score',
    });
    this.scale = scale;
    this.boundaries = scale?.boundaries || [];
    this.segments = segments;
    this.steps = stepSeries(segments, length);
    this.element.dataset.scale = scale ? 'ranking' : 'demo';
    if (scale) {
      this.element.append(h('p', { class: 'plot-note muted small' },
        `One scale for every demo of this ranking (its lowest to highest segment score); critic scores are in ${scale.units}.`,
        this.boundaries.length
          ? ` Dashed lines: the GMM's boundaries (${this.boundaries.map((b) => `${b.below} | ${b.above} at ${formatTick(b.at)}`).join(', ')}).`
          : ''));
    }
  }

  drawBoundaries(ctx, scale) {
    if (!this.boundaries.length) return;
    ctx.save();
    ctx.strokeStyle = cssVar('--plot-text');
    ctx.fillStyle = cssVar('--plot-text');
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1;
    ctx.font = '10px system-ui, sans-serif';
    ctx.textAlign = 'right';
    ctx.textBaseline = 'bottom';
    for (const b of this.boundaries) {
      const y = Math.round(scale.y(b.at)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(MARGIN.left, y);
      ctx.lineTo(MARGIN.left + scale.plotW, y);
      ctx.stroke();
      ctx.fillText(`${b.above} ↑ ${b.below} ↓`, MARGIN.left + scale.plotW - 4, y - 1);
    }
    ctx.restore();
  }

  drawData(ctx, scale) {
    const colours = { good: cssVar('--good'), okay: cssVar('--okay'), bad: cssVar('--bad') };
    const none = cssVar('--plot-text');
    let previousY = null;
    for (const step of this.steps) {
      const segment = this.segments[step.segment];
      const colour = colours[segment.component] || none;
      const y = scale.y(segment.critic);
      if (previousY !== null) {
        // The riser between two steps, thin and neutral, so each step's colour stays its segment's.
        ctx.strokeStyle = none;
        ctx.lineWidth = 1;
        ctx.beginPath();
        ctx.moveTo(scale.x(step.from), previousY);
        ctx.lineTo(scale.x(step.from), y);
        ctx.stroke();
      }
      previousY = y;
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = colour;
      ctx.beginPath();
      ctx.moveTo(scale.x(step.from), y);
      ctx.lineTo(scale.x(step.to), y);
      ctx.stroke();
      // A band along the bottom makes the component readable even where scores are close.
      ctx.fillStyle = colour;
      ctx.fillRect(scale.x(step.from), MARGIN.top + scale.plotH - 5, scale.x(step.to) - scale.x(step.from), 5);
    }
    this.drawBoundaries(ctx, scale);
  }

  segmentAt(frame) {
    const step = this.steps.find((s) => frame >= s.from && frame <= s.to) || this.steps[this.steps.length - 1];
    return step ? this.segments[step.segment] : null;
  }

  describe(frame) {
    const s = this.segmentAt(frame);
    if (!s) return `frame ${frame}`;
    return `frame ${frame}: segment ${s.index} (frames ${s.start}–${s.end - 1}), critic ${formatTick(s.critic)}, ` +
      `component ${s.component || 'none'}`;
  }
}

/** Runs of frames [from, to] owned by one segment (the one whose centre is nearest; earlier on a tie). */
export function stepSeries(segments, length) {
  if (!segments.length) return [];
  const order = segments.map((s, i) => ({ i, centre: (s.start + s.end - 1) / 2 }))
    .sort((a, b) => a.centre - b.centre || a.i - b.i);
  const midpoints = order.slice(1).map((o, k) => (order[k].centre + o.centre) / 2);
  const runs = [];
  let owner = 0;
  const last = Math.max(length - 1, 0);
  for (let frame = 0; frame <= last; frame += 1) {
    while (owner < midpoints.length && midpoints[owner] < frame) owner += 1;
    const segment = order[owner].i;
    const run = runs[runs.length - 1];
    if (run && run.segment === segment) run.to = frame;
    else {
      if (run) run.to = frame; // steps meet: the line continues to where the next one starts
      runs.push({ segment, from: frame, to: frame });
    }
  }
  return runs;
}

/**
 * How the ranked demos' scores are spread: a histogram (bars of `bins` equal widths; the part of each bar
 * that is in the selection drawn in the accent colour), with vertical marks: the selection's cut and, where
 * the score is in the segment scale's units, the GMM's boundaries.
 */
export class ScoreHistogram extends Plot {
  constructor({ values, title, xTitle, bins = 20, label }) {
    const finite = values.filter((v) => Number.isFinite(v.value));
    const [lo, hi] = extent(finite.map((v) => v.value));
    super({
      title, xDomain: [lo, hi], yDomain: [0, 1], height: 120, label,
      legend: [{ name: 'selected', colour: 'var(--accent)' }, { name: 'not selected', colour: 'var(--plot-grid)' }],
      xTitle, yTitle: 'demos',
    });
    this.values = finite;
    this.integerY = true; // counts of demos: no tick at half a demo
    this.baseDomain = [lo, hi];
    this.bins = bins;
    this.marks = [];
    // Not a `.plot`: those are a demo's stacked plots over its frames, which this is not one of.
    this.element.className = 'histogram';
    this.canvas.addEventListener('mousemove', (event) => {
      const value = this.valueAt(event.offsetX);
      if (value !== null) this.setCursor(value);
    });
    this.count();
  }

  /** The cut and the boundaries: [{at, label, kind: 'cut' | 'boundary'}]. */
  setMarks(marks) {
    this.marks = marks.filter((m) => Number.isFinite(m.at));
    const cut = this.marks.find((m) => m.kind === 'cut');
    this.element.dataset.cut = cut ? String(cut.at) : '';
    this.element.dataset.boundaries = String(this.marks.filter((m) => m.kind === 'boundary').length);
    const [lo, hi] = this.baseDomain;
    const all = [lo, hi, ...this.marks.map((m) => m.at)];
    this.xDomain = [Math.min(...all), Math.max(...all)];
    this.count();
    this.draw();
  }

  /** Which demos are selected: a Set of names (values carry `demo`). */
  setSelected(selected) {
    this.selected = selected;
    this.element.dataset.selected = String(this.values.filter((v) => selected.has(v.demo)).length);
    this.count();
    this.draw();
  }

  count() {
    const [lo, hi] = this.xDomain;
    const width = (hi - lo) / this.bins || 1;
    this.counts = Array.from({ length: this.bins }, () => ({ all: 0, selected: 0 }));
    for (const v of this.values) {
      const i = Math.min(this.bins - 1, Math.max(0, Math.floor((v.value - lo) / width)));
      this.counts[i].all += 1;
      if (this.selected?.has(v.demo)) this.counts[i].selected += 1;
    }
    const top = Math.max(1, ...this.counts.map((c) => c.all));
    this.yDomain = [0, top];
    this.binWidth = width;
  }

  // Frames are not this plot's x: the frame cursor of a demo's other plots never moves it.
  frameAt() {
    return null;
  }

  drawData(ctx, scale) {
    const [lo] = this.xDomain;
    const accent = cssVar('--accent');
    const rest = cssVar('--plot-grid');
    this.counts.forEach((c, i) => {
      const x0 = scale.x(lo + i * this.binWidth) + 1;
      const x1 = scale.x(lo + (i + 1) * this.binWidth) - 1;
      ctx.fillStyle = rest;
      ctx.fillRect(x0, scale.y(c.all), Math.max(1, x1 - x0), scale.y(0) - scale.y(c.all));
      ctx.fillStyle = accent;
      ctx.fillRect(x0, scale.y(c.selected), Math.max(1, x1 - x0), scale.y(0) - scale.y(c.selected));
    });
    ctx.font = '10px system-ui, sans-serif';
    ctx.textBaseline = 'top';
    for (const mark of this.marks) {
      const x = Math.round(scale.x(mark.at)) + 0.5;
      ctx.strokeStyle = mark.kind === 'cut' ? accent : cssVar('--plot-text');
      ctx.fillStyle = ctx.strokeStyle;
      ctx.lineWidth = mark.kind === 'cut' ? 2 : 1;
      ctx.setLineDash(mark.kind === 'cut' ? [] : [5, 4]);
      ctx.beginPath();
      ctx.moveTo(x, MARGIN.top);
      ctx.lineTo(x, MARGIN.top + scale.plotH);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.textAlign = x > MARGIN.left + scale.plotW * 0.7 ? 'right' : 'left';
      ctx.fillText(mark.label, x + (ctx.textAlign === 'left' ? 3 : -3), MARGIN.top + 2);
    }
  }

  setCursor(value) {
    this.cursor = null; // no frame cursor line; the readout names the bar under the pointer
    if (value === null || this.binWidth === undefined) {
      this.readout.textContent = '\u00a0';
      return;
    }
    const [lo] = this.xDomain;
    const i = Math.min(this.bins - 1, Math.max(0, Math.floor((value - lo) / this.binWidth)));
    const c = this.counts[i];
    this.readout.textContent = `score ${formatTick(lo + i * this.binWidth)} to ${formatTick(lo + (i + 1) * this.binWidth)}: `
      + `${c.all} demo${c.all === 1 ? '' : 's'}, ${c.selected} selected`;
  }
}
