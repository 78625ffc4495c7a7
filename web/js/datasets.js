// The datasets page: upload robomimic files (drag and drop or a file picker, with progress), and the list of
// datasets with their demo and label counts; admins may delete one. While there is none, it offers the sample.

import { api, uploadDataset } from './api.js';
import { confirmDialog } from './confirm.js';
import { formatBytes, formatDate, h, plural, setChildren } from './dom.js';
import { labelBar } from './labelbar.js';
import { sampleCard } from './sample.js';
import { getMe, isAdmin } from './session.js';
import { notify, showError } from './toast.js';

function uploader(onUploaded) {
  const queue = [];
  let busy = false;
  const progress = h('progress', { max: 100, value: 0, 'aria-label': 'Upload progress' });
  const progressText = h('span', { class: 'progress-text' });
  let abort = null;
  const cancel = h('button', { type: 'button', onclick: () => abort?.() }, 'Cancel upload');
  const status = h('div', { class: 'upload-status', hidden: true, role: 'status' }, progress, progressText, cancel);
  const input = h('input', {
    type: 'file', accept: '.hdf5,.h5,.hdf,application/x-hdf5', multiple: true, hidden: true,
    id: 'upload-input', 'aria-label': 'Choose HDF5 files to upload',
    onchange: () => {
      enqueue([...input.files]);
      input.value = '';
    },
  });

  async function next() {
    if (busy || !queue.length) return;
    busy = true;
    const file = queue.shift();
    status.hidden = false;
    progress.value = 0;
    progressText.textContent = `Uploading ${file.name}…`;
    const upload = uploadDataset(file, (loaded, total) => {
      const share = total ? loaded / total : 0;
      progress.value = Math.round(share * 100);
      progressText.textContent = share >= 1
        ? `Checking and indexing ${file.name}…`
        : `Uploading ${file.name}: ${formatBytes(loaded)} of ${formatBytes(total)} (${Math.round(share * 100)}%)`;
    });
    abort = upload.abort;
    try {
      const { dataset, created } = await upload.promise;
      notify(created
        ? `Uploaded ${dataset.name}: ${plural(dataset.num_demos, 'demo')}.`
        : `${file.name} has the same bytes as dataset ${dataset.id} (${dataset.name}), uploaded before.`, 'success');
      onUploaded();
    } catch (err) {
      showError(err, `Upload of ${file.name} failed`);
    } finally {
      abort = null;
      busy = false;
      status.hidden = queue.length === 0;
      next();
    }
  }

  function enqueue(files) {
    queue.push(...files);
    next();
  }

  const zone = h('div', {
    class: 'dropzone', 'data-testid': 'dropzone',
    ondragover: (event) => {
      event.preventDefault();
      zone.classList.add('over');
    },
    ondragleave: () => zone.classList.remove('over'),
    ondrop: (event) => {
      event.preventDefault();
      zone.classList.remove('over');
      enqueue([...event.dataTransfer.files]);
    },
  },
  h('p', {}, h('strong', {}, 'Drop robomimic HDF5 files here'), ' or ',
    h('button', { type: 'button', onclick: () => input.click() }, 'choose files'), input),
  h('p', { class: 'muted' }, 'Each file is checked (demos, observations, actions, masks) before it is stored.'));
  return h('section', { class: 'card', 'aria-labelledby': 'upload-title' },
    h('h2', { id: 'upload-title' }, 'Upload a dataset'), zone, status);
}

function datasetRow(dataset, counts, reload) {
  const remove = async () => {
    const ok = await confirmDialog(
      `Delete ${dataset.name} with its ${plural(dataset.num_demos, 'demo')}, every label, and the jobs, rankings and exports made from it?`,
      { title: `Delete dataset ${dataset.name}?` });
    if (!ok) return;
    try {
      await api(`/datasets/${dataset.id}`, { method: 'DELETE' });
      notify(`Deleted ${dataset.name}.`, 'success');
      reload();
    } catch (err) {
      showError(err, `Could not delete ${dataset.name}`);
    }
  };
  return h('tr', { 'data-dataset-id': dataset.id },
    h('td', {}, h('a', { href: `#/datasets/${dataset.id}` }, dataset.name),
      h('div', { class: 'muted small' }, dataset.env_name || '')),
    h('td', { class: 'num' }, dataset.num_demos),
    h('td', { class: 'num' }, dataset.total_steps.toLocaleString()),
    h('td', { class: 'labels-cell' }, counts ? labelBar(counts, { compact: true }) : '—'),
    h('td', { class: 'num' }, dataset.sources.length || '—'),
    h('td', { class: 'num' }, formatBytes(dataset.size_bytes)),
    h('td', {}, dataset.created_by, h('div', { class: 'muted small' }, formatDate(dataset.created_at))),
    h('td', {}, h('div', { class: 'row-actions' },
      h('a', { class: 'button', href: `#/datasets/${dataset.id}` }, 'Label'),
      h('a', { class: 'button', href: `#/datasets/${dataset.id}/train` }, 'Train'),
      isAdmin() ? h('button', { type: 'button', class: 'danger', onclick: remove, 'aria-label': `Delete ${dataset.name}` }, 'Delete') : null)));
}

export async function datasetsView(outlet) {
  const list = h('div', { class: 'table-wrap' }, h('p', { class: 'muted', role: 'status' }, 'Loading datasets…'));
  const sampleSlot = h('div');
  let sample = null;
  const dropSample = () => {
    sample?.stop();
    sample = null;
    setChildren(sampleSlot);
  };
  const load = async () => {
    try {
      const datasets = await api('/datasets');
      if (!datasets.length) {
        setChildren(list, h('p', { class: 'empty' }, isAdmin()
          ? 'No datasets yet: upload a robomimic HDF5 file, or add the sample dataset.'
          : 'No datasets yet: an admin has to upload one.'));
        if (!sample) {
          sample = sampleCard(load);
          setChildren(sampleSlot, sample.element);
        }
        return;
      }
      dropSample();
      setChildren(list, h('table', { class: 'data-table', 'aria-label': 'Datasets' },
        h('thead', {}, h('tr', {},
          ['Name', 'Demos', 'Steps', 'Labels', 'Sources', 'Size', 'Uploaded', ''].map((t) => h('th', { scope: 'col' }, t)))),
        h('tbody', {}, datasets.map((d) => datasetRow(d, d.label_counts, load)))));
    } catch (err) {
      setChildren(list, h('p', { class: 'error-text', role: 'alert' }, `Could not load the datasets: ${err.message}`));
      showError(err);
    }
  };
  // A file dropped beside the zone would make the browser open it in place of the app.
  const keepPage = (event) => {
    if (event.dataTransfer?.types.includes('Files')) event.preventDefault();
  };
  window.addEventListener('dragover', keepPage);
  window.addEventListener('drop', keepPage);
  const me = getMe();
  outlet.append(h('section', { class: 'page' },
    h('h1', {}, 'Datasets'),
    sampleSlot,
    isAdmin()
      ? uploader(load)
      : h('p', { class: 'note' }, `Uploading, training and exporting need the admin role; you are signed in as ${me.name} (${me.role}), who may read and label.`),
    h('section', { class: 'card', 'aria-labelledby': 'datasets-title' }, h('h2', { id: 'datasets-title' }, 'All datasets'), list)));
  await load();
  return () => {
    dropSample();
    window.removeEventListener('dragover', keepPage);
    window.removeEventListener('drop', keepPage);
  };
}
