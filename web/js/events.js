// Following a job live: the API's server-sent events (`progress` while it changes, one `end`), opened with
// the token in the address since EventSource cannot send headers.

import { api, apiUrl, withToken } from './api.js';

export const FINISHED = new Set(['succeeded', 'failed', 'cancelled', 'deleted']);

/**
 * Call onState({id, status, progress, message, error?, metrics?}) for each event of job `jobId`, and
 * onEnd(state) once when it has finished. Returns a function that stops watching.
 *
 * EventSource reconnects by itself after a dropped connection; when it gives up (the server refused the
 * stream, e.g. the job is gone or the token was revoked), the job is read once with a plain request so
 * the page shows the real reason instead of waiting forever.
 */
export function watchJob(jobId, { onState, onEnd, onError }) {
  let done = false;
  const source = new EventSource(withToken(apiUrl(`/jobs/${jobId}/events`)));

  const finish = (state) => {
    if (done) return;
    done = true;
    source.close();
    onEnd?.(state);
  };
  const handle = (event) => {
    if (done) return;
    const state = JSON.parse(event.data);
    onState?.(state);
    if (event.type === 'end' || FINISHED.has(state.status)) finish(state);
  };
  source.addEventListener('progress', handle);
  source.addEventListener('end', handle);
  source.addEventListener('error', async () => {
    if (done || source.readyState !== EventSource.CLOSED) return; // a reconnect is under way
    try {
      const job = await api(`/jobs/${jobId}`);
      onState?.(job);
      if (FINISHED.has(job.status)) finish(job);
      else onError?.(new Error('lost the live progress stream; reload the page to follow the job again'));
    } catch (err) {
      done = true;
      onError?.(err);
    }
  });
  return () => {
    done = true;
    source.close();
  };
}
