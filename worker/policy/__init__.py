"""Behaviour cloning on a selection of demos, and the success of the policy in simulation.

How a user judges a selection the way the curation literature does: train robomimic's BC-RNN (a two-layer LSTM
with a GMM action head) on the demos, roll it out in robosuite from the file's own `env_args`, and report the
success rate with its 95% interval. `config` holds the hyperparameters (robomimic's low-dim MH settings),
`gmm_head` the action distribution, `network` the recurrent policy, `sequences` the training windows,
`trainer` the training loop and the saved policy, `rollout` the episodes in worker processes, `check` the
whole check (train, roll out, film) that the CLI, the job kind and the bench share.

The names below load their module when first used, so that the API and the CLI, which check a request against
`config` and `check`, start without torch (tests/test_import_weight.py).
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "BCRNNConfig": "config",
    "BCRNNPolicy": "trainer",
    "EpisodeResult": "rollout",
    "RolloutReport": "rollout",
    "evaluate_policy": "rollout",
    "read_env_args": "rollout",
    "train_from_file": "trainer",
    "train_policy": "trainer",
    "wilson_interval": "rollout",
}

__all__ = ["BCRNNConfig", "BCRNNPolicy", "EpisodeResult", "RolloutReport", "evaluate_policy", "read_env_args",
           "train_from_file", "train_policy", "wilson_interval"]


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
