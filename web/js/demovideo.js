// One demo's video: asks the API for it (GET .../video answers 202 with the job's progress until it is made,
// 422 when the file cannot be filmed), shows the progress, then plays the MP4. Its clock is the demo's steps:
// video frame k is step k * stride, shown from k / fps seconds. `onFrame(step)` reports the step under the
// playhead as it plays or is sought; `seek(step)` moves the playhead there.

import { api, apiUrl, withToken } from './api.js';
import { h } from './dom.js';

const POLL_MS = 1000;

export class DemoVideo {
  /** dataset: GET /datasets/{id}; onFrame(step): the playhead moved; label: the accessible name's prefix;
   * testid: the video's data-testid (its status line's is `${testid}-status`). */
  constructor(dataset, { onFrame = null, label = 'Video', testid = 'demo-video' } = {}) {
    this.dataset = dataset;
    this.onFrame = onFrame;
    this.label = label;
    this.demo = null;
    this.info = null; // GET .../video once ready
    this.step = null; // the step last reported
    this.wantPlaying = false; // the person pressed play: the next demo plays on as well
    this.poll = null;
    this.request = null;

    this.video = h('video', {
      class: 'demo-video', muted: true, playsInline: true, loop: true, preload: 'auto',
      'data-testid': testid, hidden: true,
    });
    this.video.muted = true; // a property as well: muted autoplay is what browsers allow without a click
    this.status = h('div', { class: 'video-status muted small', role: 'status', 'data-testid': `${testid}-status` });
    this.progress = h('progress', { max: 1, value: 0, hidden: true });
    // Its own play button instead of the browser's controls: the demo view's frame slider is the seek bar, and
    // a demo of a second or two would leave the browser's bar and loading spinner over most of the picture.
    this.playButton = h('button', {
      type: 'button', class: 'video-play', hidden: true, 'aria-pressed': 'false', 'data-testid': `${testid}-play`,
      onclick: () => this.toggle(),
    }, 'Play');
    this.video.addEventListener('click', () => this.toggle());
    this.element = h('div', { class: 'video-box' }, this.video,
      h('div', { class: 'video-wait' }, this.playButton, this.progress, this.status));

    this.video.addEventListener('play', () => {
      this.wantPlaying = true;
      this.showPlaying(true);
      this.follow();
    });
    this.video.addEventListener('pause', () => {
      if (!this.video.seeking && !this.video.ended) this.wantPlaying = false;
      this.showPlaying(false);
    });
    for (const event of ['seeked', 'timeupdate', 'loadeddata']) this.video.addEventListener(event, () => this.report());
    this.video.addEventListener('error', () => {
      if (this.info) this.say(`The video did not play (${this.video.error?.message || 'a decoding error'}).`);
    });
  }

  showPlaying(playing) {
    this.playButton.textContent = playing ? 'Pause' : 'Play';
    this.playButton.setAttribute('aria-pressed', String(playing));
    this.playButton.setAttribute('aria-label', `${playing ? 'Pause' : 'Play'} the video${this.demo ? ` of ${this.demo}` : ''}`);
  }

  toggle() {
    if (!this.info) return;
    if (this.video.paused) this.video.play().catch(() => {});
    else this.video.pause();
  }

  /** The step shown at the playhead (clamped to the demo). */
  currentStep() {
    if (!this.info) return null;
    const frame = Math.min(Math.floor(this.video.currentTime * this.info.fps + 1e-6), this.info.frames - 1);
    return Math.min(Math.max(frame, 0) * this.info.stride, this.info.length - 1);
  }

  report() {
    const step = this.currentStep();
    if (step === null || step === this.step) return;
    this.step = step;
    this.onFrame?.(step);
  }

  /** While playing, report every frame the browser paints (timeupdate fires only a few times a second). */
  follow() {
    const tick = () => {
      if (this.video.paused || !this.info) return;
      this.report();
      if (this.video.requestVideoFrameCallback) this.video.requestVideoFrameCallback(tick);
      else requestAnimationFrame(tick);
    };
    tick();
  }

  /** Move the playhead to `step` (the middle of the frame that shows it). */
  seek(step) {
    if (!this.info || this.video.readyState < 1) return;
    const frame = Math.min(Math.floor(step / this.info.stride), this.info.frames - 1);
    const time = (frame + 0.5) / this.info.fps;
    this.step = frame * this.info.stride;
    if (Math.abs(this.video.currentTime - time) > 0.25 / this.info.fps) this.video.currentTime = time;
  }

  say(text, { error = false } = {}) {
    this.status.textContent = text;
    this.status.classList.toggle('error-text', error);
  }

  /** Load demo `name`'s video, waiting (and showing the progress) while it is made. */
  async show(name, { retry = false } = {}) {
    clearTimeout(this.poll);
    this.request?.abort();
    const request = new AbortController();
    this.request = request;
    if (this.demo !== name) {
      this.demo = name;
      this.info = null;
      this.step = null;
      this.video.hidden = true;
      this.playButton.hidden = true;
      this.video.removeAttribute('src');
      this.video.load();
      this.say(`Loading the video of ${name}…`);
    }
    let answer;
    try {
      answer = await api(`/datasets/${this.dataset.id}/demos/${encodeURIComponent(name)}/video`, {
        query: retry ? { retry: 'true' } : undefined, signal: request.signal,
      });
    } catch (err) {
      if (err.name === 'AbortError' || this.demo !== name) return;
      this.progress.hidden = true;
      this.say(err.status === 422 ? err.message : `No video: ${err.message}`, { error: err.status !== 422 });
      if (err.status === 422 && err.message.includes('retry=true')) {
        this.status.append(' ', h('button', { type: 'button', class: 'link', onclick: () => this.show(name, { retry: true }) }, 'Try again'));
      }
      return;
    }
    if (this.demo !== name) return;
    if (answer.status !== 'ready') {
      this.progress.hidden = false;
      this.progress.value = answer.progress || 0;
      const how = answer.source === 'rendered' ? 'Rendering the video from the stored states' : 'Encoding the video';
      this.say(answer.status === 'queued'
        ? `${how}: queued (job ${answer.job_id}), waiting for a worker…`
        : `${how}: ${Math.round((answer.progress || 0) * 100)}% (${answer.message || 'running'})`);
      this.poll = setTimeout(() => this.show(name), POLL_MS);
      return;
    }
    this.progress.hidden = true;
    this.info = answer;
    this.say(`${answer.source === 'rendered' ? 'Rendered from the stored states' : 'From the image obs'}, `
      + `${answer.fps} frames/s${answer.stride > 1 ? `, every ${answer.stride} steps` : ''}`);
    this.video.src = withToken(apiUrl(answer.url.replace(/^\/api\/v1/, '')));
    this.video.hidden = false;
    this.playButton.hidden = false;
    this.showPlaying(!this.video.paused);
    this.video.setAttribute('aria-label', `${this.label}: ${name}`);
    if (this.wantPlaying) this.video.play().catch(() => { /* the person presses play */ });
  }

  play() {
    return this.video.play();
  }

  pause() {
    this.video.pause();
  }

  destroy() {
    clearTimeout(this.poll);
    this.request?.abort();
    this.video.pause();
    this.video.removeAttribute('src');
  }
}
