"""BC-RNN's hyperparameters, as robomimic trains it on low-dim multi-human (MH) data.

Each value quotes where robomimic sets it: `generate_paper_configs.py` (the configs of the robomimic paper,
Mandlekar et al., CoRL 2021: `modify_config_for_default_low_dim_exp` and `modify_bc_rnn_config_for_dataset`)
or the defaults of `config/bc_config.py`. Values checked against robomimic's source with the search tool say
"confirmed"; those written from knowledge of robomimic and not found there say "not confirmed". The values are
written here, not imported: Discern does not depend on robomimic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from worker.l2d.data import DEFAULT_OBS_KEYS


@dataclass(frozen=True)
class BCRNNConfig:
    # observation.modalities.obs.low_dim = [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    # (modify_config_for_default_low_dim_exp; confirmed)
    obs_keys: tuple[str, ...] = DEFAULT_OBS_KEYS
    # train.seq_length = 10 and algo.rnn.horizon = 10 (modify_bc_rnn_config_for_dataset; confirmed): training
    # windows of 10 steps, and at rollout the LSTM state is reset every 10 steps, as robomimic's BC_RNN does
    rnn_horizon: int = 10
    # algo.rnn.hidden_dim = 400 for low-dim ph/mh (modify_bc_rnn_config_for_dataset; confirmed)
    rnn_hidden_dim: int = 400
    # algo.rnn.num_layers = 2, algo.rnn.rnn_type = "LSTM" (bc_config.py defaults; not confirmed)
    rnn_num_layers: int = 2
    # algo.actor_layer_dims = () : no MLP between the LSTM and the GMM head (modify_bc_rnn_config_for_dataset;
    # confirmed)
    actor_layer_dims: tuple[int, ...] = ()
    # algo.gmm.enabled = True for ph/mh (modify_bc_rnn_config_for_dataset; confirmed)
    # algo.gmm.num_modes = 5 (bc_config.py; confirmed)
    gmm_num_modes: int = 5
    # algo.gmm.min_std = 0.0001, added to softplus of the std output (std_activation "softplus"; bc_config.py;
    # confirmed)
    gmm_min_std: float = 1e-4
    # algo.gmm.low_noise_eval = True: at rollout every mode's std is set to 1e-4 (bc_config.py; confirmed)
    low_noise_eval: bool = True
    # algo.optim_params.policy.learning_rate.initial = 1e-4, Adam (modify_bc_rnn_config_for_dataset; confirmed);
    # no decay (epoch_schedule = [], bc_config.py; not confirmed)
    learning_rate: float = 1e-4
    # algo.optim_params.policy.regularization.L2 = 0.0 (bc_config.py; not confirmed)
    weight_decay: float = 0.0
    # train.batch_size = 100 (modify_config_for_default_low_dim_exp; confirmed)
    batch_size: int = 100
    # experiment.epoch_every_n_steps = 100 (modify_config_for_default_low_dim_exp; confirmed): the training curve
    # keeps the mean loss of each such epoch
    steps_per_epoch: int = 100
    # train.num_epochs = 2000 (modify_config_for_default_low_dim_exp; confirmed): 2000 x 100 gradient steps
    epochs: int = 2000
    # train.hdf5_normalize_obs is False in robomimic (not confirmed); Discern z-normalises each obs channel with the
    # training demos' statistics, so keys of very different scales (positions, quaternions) train alike
    normalize_obs: bool = True
    # train.seed = 1 (robomimic's base config; not confirmed)
    seed: int = 1
    device: str = "auto"  # "auto" (CUDA when there is one), "cpu" or "cuda"
    # torch's intra-op threads while training (worker/l2d/pipeline.py with_cpu_threads says why 1 on shared cores);
    # None leaves torch's own choice
    cpu_threads: int | None = 1

    def __post_init__(self) -> None:
        for name in ("rnn_horizon", "rnn_hidden_dim", "rnn_num_layers", "gmm_num_modes", "batch_size",
                     "steps_per_epoch", "epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not self.obs_keys:
            raise ValueError("obs_keys names no observation")
        if isinstance(self.obs_keys, str):
            raise TypeError("obs_keys must be a sequence of keys, not one string")
        if self.gmm_min_std <= 0 or self.learning_rate <= 0 or self.weight_decay < 0:
            raise ValueError("gmm_min_std and learning_rate must be positive, weight_decay not negative")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        object.__setattr__(self, "obs_keys", tuple(self.obs_keys))
        object.__setattr__(self, "actor_layer_dims", tuple(int(n) for n in self.actor_layer_dims))

    @property
    def train_steps(self) -> int:
        return self.epochs * self.steps_per_epoch

    def replace(self, **changes: Any) -> BCRNNConfig:
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["obs_keys"] = list(self.obs_keys)
        out["actor_layer_dims"] = list(self.actor_layer_dims)
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BCRNNConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown BC-RNN config fields: {', '.join(sorted(unknown))}")
        values = dict(data)
        for name in ("obs_keys", "actor_layer_dims"):
            if name in values:
                values[name] = tuple(values[name])
        return cls(**values)
