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
  constructor({ title, xDomain, yDomain, height = 100, legend = [], legendLabel = null, label }) {
    this.xDomain = xDomain;
    this.yDomain = yDomain;
    this.height = height;
    this.cursor = null;
    this.onHover = null;
    this.canvas = h('canvas', { role: 'img', 'aria-label': label || title });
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
    if (width <= 0) return null;
    const [x0, x1] = this.xDomain;
    const t = (offsetX - MARGIN.left) / width;
    return Math.round(Math.min(Math.max(t, 0), 1) * (x1 - x0) + x0);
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
    const plotH = this.height - MARGIN.top - MARGIN.bottom;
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
    for (const tick of niceTicks(y0, y1, 4)) {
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
 * L2D's segment scores as a step plot: each frame takes the critic score of the segment whose centre is
 * nearest (segments overlap: 48 frames every ~12), as the Rerun recording does; each step is coloured by the
 * GMM component its segment fell in.
 */
export class SegmentPlot extends Plot {
  constructor({ segments, length }) {
    const components = ['good', 'okay', 'bad'];
    super({
      title: 'Segment critic score',
      xDomain: [0, Math.max(length - 1, 1)],
      yDomain: extent(segments.map((s) => s.critic)),
      height: 100,
      legend: components.map((c) => ({ name: c, colour: `var(--${c})` })),
      legendLabel: 'GMM component',
      label: `critic score of ${segments.length} segments over frames 0 to ${length - 1}`,
    });
    this.segments = segments;
    this.steps = stepSeries(segments, length);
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
