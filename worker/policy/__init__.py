"""Behaviour cloning on a selection of demos, and the success of the policy in simulation.

How a user judges a selection the way the curation literature does: train robomimic's BC-RNN (a two-layer LSTM
with a GMM action head) on the demos, roll it out in robosuite from the file's own `env_args`, and report the
success rate with its 95% interval. `config` holds the hyperparameters (robomimic's low-dim MH settings),
`gmm_head` the action distribution, `network` the recurrent policy, `sequences` the training windows,
`trainer` the training loop and the saved policy, `rollout` the episodes in worker processes.
"""

from worker.policy.config import BCRNNConfig
from worker.policy.rollout import EpisodeResult, RolloutReport, evaluate_policy, read_env_args, wilson_interval
from worker.policy.trainer import BCRNNPolicy, train_from_file, train_policy

__all__ = [
    "BCRNNConfig",
    "BCRNNPolicy",
    "EpisodeResult",
    "RolloutReport",
    "evaluate_policy",
    "read_env_args",
    "train_from_file",
    "train_policy",
    "wilson_interval",
]
