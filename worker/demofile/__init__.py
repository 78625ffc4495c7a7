"""robomimic-format demonstration files: lazy reading, validation and writing.

Every part of Discern that touches demonstrations goes through this package, so the
rules about what a usable file looks like live in one place. It is split by concept
(`reading`, `validation`, `writing`, and `common` for the name rules they share);
import from the package itself, which re-exports the public names.

Layout (robomimic v0.1 and v1.5)::

    data/                       attrs: env_args (JSON, str or bytes), total (optional)
    data/demo_N/                attrs: num_samples (optional), model_file (optional)
    data/demo_N/actions         (T, A)
    data/demo_N/obs/<key>       (T, ...)            required, at least one key
    data/demo_N/next_obs/<key>  (T, ...)            optional
    data/demo_N/states          (T, S)              optional
    data/demo_N/rewards         (T,)                optional
    data/demo_N/dones           (T,)                optional
    mask/<filter_key>           1-d demo names      optional
"""

from __future__ import annotations

from worker.demofile.common import MAX_DEMO_NAME, abbreviated, demo_sort_key
from worker.demofile.reading import ArrayInfo, DemoFile, DemoInfo
from worker.demofile.validation import validate
from worker.demofile.writing import (
    LABEL_ATTR,
    PROVENANCE_ATTR,
    RANK_ATTR,
    SCORE_ATTR,
    SELECTED_KEY,
    DemoWriter,
    Verdict,
    add_masks,
    write_export,
    write_subset,
)
from worker.hdf5_guard import DemoFileError, FileLimits

__all__ = [
    "LABEL_ATTR",
    "MAX_DEMO_NAME",
    "PROVENANCE_ATTR",
    "RANK_ATTR",
    "SCORE_ATTR",
    "SELECTED_KEY",
    "ArrayInfo",
    "DemoFile",
    "DemoFileError",
    "DemoInfo",
    "DemoWriter",
    "FileLimits",
    "Verdict",
    "abbreviated",
    "add_masks",
    "demo_sort_key",
    "validate",
    "write_export",
    "write_subset",
]
