// Talking to the Discern API: every request carries the bearer token, every refusal becomes an ApiError
// with the server's own message, and a 401 signs the user out with that message.

import { getToken, signOut } from './session.js';

export const API = '/api/v1';

export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
  }
}

/**
 * The readable message of an error body. The API answers `{"detail": "..."}`; request validation may
 * give `detail` as a list of pydantic errors `{loc, msg}`.
 */
export function detailMessage(body, fallback) {
  const detail = body?.detail;
  if (typeof detail === 'string' && detail) return detail;
  if (Array.isArray(detail) && detail.length) {
    return detail
      .map((e) => {
        const where = (e.loc || []).filter((part) => part !== 'body').join('.');
        return where ? `${where}: ${e.msg}` : e.msg;
      })
      .join('; ');
  }
  return fallback;
}

function buildQuery(query) {
  if (!query) return '';
  const params = new URLSearchParams();
  for (const [key, value] of Object.entries(query)) {
    if (value === null || value === undefined || value === '') continue;
    for (const item of Array.isArray(value) ? value : [value]) params.append(key, String(item));
  }
  const text = params.toString();
  return text ? `?${text}` : '';
}

async function errorFrom(response) {
  const fallback = `${response.status} ${response.statusText || 'error'}`;
  let body = null;
  try {
    body = await response.json();
  } catch {
    // not JSON (a proxy's HTML page, an empty HEAD answer): the status line is all there is
  }
  return new ApiError(response.status, detailMessage(body, fallback));
}

function authHeaders() {
  const token = getToken();
  return token ? { Authorization: `Bearer ${token}` } : {};
}

/**
 * Call `method path` under /api/v1 and return the parsed JSON (null for 204).
 * options: {query, body (JSON), signal, method}
 */
export async function api(path, { method = 'GET', query, body, signal } = {}) {
  const headers = authHeaders();
  const init = { method, headers, signal };
  if (body !== undefined) {
    headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(`${API}${path}${buildQuery(query)}`, init);
  } catch (err) {
    if (err.name === 'AbortError') throw err;
    throw new ApiError(0, `cannot reach the server (${err.message})`);
  }
  if (!response.ok) {
    const error = await errorFrom(response);
    if (response.status === 401) signOut(error.message);
    throw error;
  }
  if (response.status === 204) return null;
  return response.json();
}

/**
 * Whether a GET would succeed, asked with HEAD (no body moves); for files that appear later, such as
 * recordings. Returns {ok: true} or {ok: false, status, message} with the server's message (HEAD answers
 * carry none, so a failed HEAD is followed by a GET of the small error body).
 */
export async function probe(path) {
  const url = `${API}${path}`;
  let response;
  try {
    response = await fetch(url, { method: 'HEAD', headers: authHeaders() });
    if (response.ok) return { ok: true };
    const controller = new AbortController();
    response = await fetch(url, { headers: authHeaders(), signal: controller.signal });
    if (response.ok) {
      controller.abort(); // it appeared in between; do not download it here
      return { ok: true };
    }
  } catch (err) {
    return { ok: false, status: 0, message: `cannot reach the server (${err.message})` };
  }
  const error = await errorFrom(response);
  if (response.status === 401) signOut(error.message);
  return { ok: false, status: error.status, message: error.message };
}

/**
 * An address the browser opens by itself (EventSource, links, the Rerun viewer), which cannot send an
 * Authorization header: the token goes in `access_token` (the API takes it on GET and HEAD only).
 */
export function withToken(url) {
  const token = getToken();
  if (!token) return url;
  return `${url}${url.includes('?') ? '&' : '?'}access_token=${encodeURIComponent(token)}`;
}

export function apiUrl(path, query) {
  return `${API}${path}${buildQuery(query)}`;
}

/**
 * Upload a file as the raw request body with XMLHttpRequest, whose upload events give progress (fetch has
 * none). onProgress(loaded, total). Returns {promise, abort}; the promise resolves to {dataset, created}.
 */
export function uploadDataset(file, onProgress) {
  const xhr = new XMLHttpRequest();
  const promise = new Promise((resolve, reject) => {
    xhr.open('POST', `${API}/datasets${buildQuery({ name: file.name })}`);
    const token = getToken();
    if (token) xhr.setRequestHeader('Authorization', `Bearer ${token}`);
    xhr.setRequestHeader('Content-Type', 'application/x-hdf5');
    xhr.responseType = 'json';
    xhr.upload.addEventListener('progress', (event) => {
      onProgress(event.loaded, event.lengthComputable ? event.total : file.size);
    });
    xhr.addEventListener('load', () => {
      if (xhr.status === 200 || xhr.status === 201) {
        resolve({ dataset: xhr.response, created: xhr.status === 201 });
        return;
      }
      const error = new ApiError(xhr.status, detailMessage(xhr.response, `${xhr.status} ${xhr.statusText}`));
      if (xhr.status === 401) signOut(error.message);
      reject(error);
    });
    xhr.addEventListener('error', () => reject(new ApiError(0, 'the upload failed: the connection was lost')));
    xhr.addEventListener('abort', () => reject(new ApiError(0, 'the upload was cancelled')));
    xhr.send(file);
  });
  return { promise, abort: () => xhr.abort() };
}

/** Every item of a paged listing (`limit` ≤ 1000 per request). */
export async function fetchAll(path, query = {}, pageSize = 1000) {
  const items = [];
  for (let offset = 0; ; offset += pageSize) {
    const page = await api(path, { query: { ...query, offset, limit: pageSize } });
    items.push(...page.items);
    if (items.length >= page.total || page.items.length === 0) return { items, page };
  }
}
