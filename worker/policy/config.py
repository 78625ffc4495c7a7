"""BC-RNN's hyperparameters, as robomimic trains it on low-dim multi-human (MH) data.

Each value quotes where robomimic sets it: `generate_paper_configs.py` (the configs of the robomimic paper,
Mandlekar et al., CoRL 2021: `modify_config_for_default_low_dim_exp` and `modify_bc_rnn_config_for_dataset`)
or the defaults of `config/bc_config.py`. Values checked against robomimic's source with the search tool say
"confirmed"; those written from knowledge of robomimic and not found there say "not confirmed". The values are
written here, not imported: Discern does not depend on robomimic.
"""

from __future__ import annotations

import dataclasses
import math
import typing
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
        """A config from JSON values, each checked by `check_field` (its type and range) before the rules between
        fields; ValueError naming the field."""
        unknown = set(data) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown BC-RNN config fields: {', '.join(sorted(unknown))}")
        return cls(**{name: check_field(name, value) for name, value in data.items()})


FIELDS = tuple(f.name for f in dataclasses.fields(BCRNNConfig))
# Upper bounds of the whole-number fields, so a request cannot ask for a network or a run no machine holds
# (the lower bound of each is 1, of cpu_threads too; seed takes any whole number).
MAXIMA = {"rnn_horizon": 1000, "rnn_hidden_dim": 4096, "rnn_num_layers": 16, "gmm_num_modes": 100,
          "batch_size": 100_000, "steps_per_epoch": 1_000_000, "epochs": 1_000_000, "cpu_threads": 1024}


def check_field(name: str, value: Any) -> Any:
    """`value` as field `name` holds it (a list as a tuple, a whole number as a float where a number is wanted),
    or a ValueError saying which rule it breaks ("epochs: expected a whole number, got 'ten'")."""
    hints = typing.get_type_hints(BCRNNConfig)
    if name not in hints:
        raise ValueError(f"{name}: not a field of BCRNNConfig (its fields: {', '.join(FIELDS)})")
    hint = hints[name]
    whole = hint is int or hint == (int | None)
    if hint == (int | None) and value is None:
        return None
    if whole:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name}: expected a whole number, got {value!r}")
        if name != "seed" and not 1 <= value <= MAXIMA.get(name, value):
            raise ValueError(f"{name}: must be from 1 to {MAXIMA.get(name, value)}, got {value}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or (
                isinstance(value, float) and not math.isfinite(value)) or abs(value) > 1e300:
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
        return float(value)
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ValueError(f"{name}: expected {'true or false' if hint is bool else 'text'}, got {value!r}")
        return value
    item = typing.get_args(hint)[0]  # tuple[str, ...] or tuple[int, ...]
    if isinstance(value, str | bytes) or not isinstance(value, list | tuple) or not all(
            isinstance(v, item) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{name}: expected a list of {'keys' if item is str else 'whole numbers'}, got {value!r}")
    if item is int and not all(1 <= v <= 4096 for v in value):
        raise ValueError(f"{name}: each layer must be from 1 to 4096 wide, got {list(value)}")
    return tuple(value)
