"""Training BC-RNN on demos, and the trained policy: acting closed-loop, saving and loading.

`train_policy(demos, config)` (or `train_from_file(path, filter_key=...)`) gives a `BCRNNPolicy`; `save(dir)`
writes its weights, config and observation normaliser, so a rollout process can `BCRNNPolicy.load(dir)` it.
The loss is robomimic's BC-GMM loss: the negative log-likelihood of the demo's action under the mixture, averaged
over the steps of each window.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from worker.demofile import demo_sort_key
from worker.l2d.data import Demo, ProgressFn, load_demos
from worker.l2d.features import Normalizer
from worker.policy.config import BCRNNConfig
from worker.policy.network import BCRNNNetwork, LSTMState
from worker.policy.sequences import Windows, flat_obs

FORMAT_VERSION = 1
_META = "policy.json"
_WEIGHTS = "weights.pt"
_NORMALIZER = "normalizer.npz"


def resolve_device(name: str) -> torch.device:
    """The torch device a config names ("auto": CUDA when there is one). As worker/l2d/pipeline.py's, without
    importing the ranking method (scikit-learn and all), which every rollout process would pay for at start."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' asked for, but no CUDA device is available")
    return torch.device(name)


def _obs_widths(demo: Demo, keys: Sequence[str]) -> dict[str, int]:
    return {key: int(np.prod(np.asarray(demo.obs[key]).shape[1:], dtype=int)) for key in keys}


def _check_demos(demos: Sequence[Demo], keys: Sequence[str]) -> tuple[dict[str, int], int]:
    """The obs widths and action width every demo shares; ValueError naming the demo that differs."""
    if not demos:
        raise ValueError("no demos to train on")
    missing = [key for key in keys if key not in demos[0].obs]
    if missing:
        raise ValueError(f"obs keys {', '.join(missing)} are not in demo {demos[0].name}; it has "
                         f"{', '.join(sorted(demos[0].obs))}")
    widths, action_dim = _obs_widths(demos[0], keys), int(demos[0].actions.shape[1])
    for demo in demos:
        if demo.length < 1:
            raise ValueError(f"{demo.name} has no steps")
        if any(key not in demo.obs for key in keys) or _obs_widths(demo, keys) != widths:
            raise ValueError(f"{demo.name}'s observations differ in keys or widths from {demos[0].name}'s")
        if demo.actions.ndim != 2 or demo.actions.shape[1] != action_dim:
            raise ValueError(f"{demo.name}'s actions are {demo.actions.shape[1:]} wide, {demos[0].name}'s "
                             f"({action_dim},)")
    return widths, action_dim


def window_loss(network: BCRNNNetwork, obs: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor
                ) -> torch.Tensor:
    """Mean negative log-likelihood of the actions over the windows' valid steps."""
    params, _ = network(obs)
    log_prob = params.log_prob(actions)
    return -(log_prob * valid).sum() / valid.sum().clamp(min=1.0)


class BCRNNPolicy:
    """A BC-RNN policy over `config.obs_keys`; `reset()` then `act(obs)` once per step of an episode."""

    def __init__(self, config: BCRNNConfig, obs_widths: Mapping[str, int], action_dim: int,
                 normalizer: Normalizer | None, network: BCRNNNetwork | None = None):
        self.config = config
        self.device = resolve_device(config.device)
        self.obs_widths = dict(obs_widths)
        self.action_dim = action_dim
        self.normalizer = normalizer
        if network is None:
            torch.manual_seed(config.seed)  # the same seed, the same initial weights
            network = BCRNNNetwork(config, sum(self.obs_widths.values()), action_dim)
        self.network = network.to(self.device)
        self.history: list[float] = []  # mean loss of each epoch (config.steps_per_epoch gradient steps)
        self._state: LSTMState | None = None
        self._steps = 0

    # -- training
    @classmethod
    def untrained(cls, demos: Sequence[Demo], config: BCRNNConfig | None = None) -> BCRNNPolicy:
        """The network as initialised from the config's seed, with the obs normaliser of `demos` (not yet fitted)."""
        config = config or BCRNNConfig()
        widths, action_dim = _check_demos(demos, config.obs_keys)
        normalizer = (Normalizer.fit([flat_obs(d.obs, config.obs_keys) for d in demos])
                      if config.normalize_obs else None)
        return cls(config, widths, action_dim, normalizer)

    def windows(self, demos: Sequence[Demo]) -> Windows:
        _check_demos(demos, self.config.obs_keys)
        return Windows.of(demos, self.config.obs_keys, self.normalizer, self.config.rnn_horizon, self.device)

    def fit(self, demos: Sequence[Demo], *, progress: ProgressFn | None = None) -> BCRNNPolicy:
        """Adam on random batches of windows for `config.epochs` x `config.steps_per_epoch` steps."""
        cfg = self.config
        windows = self.windows(demos)
        generator = torch.Generator().manual_seed(cfg.seed)
        optimizer = torch.optim.Adam(self.network.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        before = torch.get_num_threads()
        if cfg.cpu_threads:
            torch.set_num_threads(cfg.cpu_threads)
        try:
            self.network.train()
            for epoch in range(cfg.epochs):
                total = 0.0
                for _ in range(cfg.steps_per_epoch):
                    which = torch.randint(len(windows), (cfg.batch_size,), generator=generator).to(self.device)
                    loss = window_loss(self.network, *windows.batch(which))
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    total += float(loss.detach())
                self.history.append(total / cfg.steps_per_epoch)
                if progress:
                    progress((epoch + 1) / cfg.epochs,
                             f"BC-RNN epoch {epoch + 1}/{cfg.epochs}: loss {self.history[-1]:.3f}")
        finally:
            torch.set_num_threads(before)
            self.network.eval()
        return self

    @torch.no_grad()
    def loss_on(self, demos: Sequence[Demo]) -> float:
        """The mean loss over every window of `demos` (a fixed batch: no sampling)."""
        windows = self.windows(demos)
        return float(window_loss(self.network, *windows.batch(torch.arange(len(windows), device=self.device))))

    # -- acting
    def reset(self) -> None:
        """Start an episode: no LSTM state."""
        self._state, self._steps = None, 0

    @torch.no_grad()
    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action for one step's observation, drawn from the mixture (low-noise: each mode's mean, nearly).

        Like robomimic's BC_RNN rollouts, the LSTM state carries over steps and is reset every `rnn_horizon`
        steps, the length of the windows it was trained on. The draw uses torch's global generator: seed it per
        episode (`torch.manual_seed`) for a reproducible rollout.
        """
        missing = [key for key in self.config.obs_keys if key not in obs]
        if missing:
            raise ValueError(f"the observation lacks {', '.join(missing)}, which the policy was trained on")
        row = {key: np.asarray(obs[key]).reshape(1, -1) for key in self.config.obs_keys}
        for key, width in self.obs_widths.items():
            if row[key].shape[1] != width:
                raise ValueError(f"obs {key} is {row[key].shape[1]} wide; the policy was trained on {width}")
        flat = flat_obs(row, self.config.obs_keys)
        if self.normalizer is not None:
            flat = self.normalizer(flat)
        if self._steps % self.config.rnn_horizon == 0:
            self._state = None
        self.network.eval()
        params, self._state = self.network(
            torch.as_tensor(flat, dtype=torch.float32, device=self.device)[None], self._state)
        if self.config.low_noise_eval:
            params = params.low_noise(self.config.gmm_min_std)
        self._steps += 1
        return params.distribution().sample()[0, 0].cpu().numpy().astype(np.float64)

    # -- persistence
    def save(self, directory: str | os.PathLike) -> Path:
        """Write weights, config, obs widths, normaliser and training curve to `directory`."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save(self.network.state_dict(), directory / _WEIGHTS)
        if self.normalizer is not None:
            np.savez(directory / _NORMALIZER, mean=self.normalizer.mean, std=self.normalizer.std)
        meta = {"format_version": FORMAT_VERSION, "method": "bc_rnn_gmm", "config": self.config.to_json(),
                "obs_widths": self.obs_widths, "action_dim": self.action_dim, "history": self.history,
                "versions": {"torch": torch.__version__, "numpy": np.__version__,
                             "python": platform.python_version()}}
        (directory / _META).write_text(json.dumps(meta, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | None = None) -> BCRNNPolicy:
        directory = Path(directory)
        if not (directory / _META).is_file():
            raise ValueError(f"{directory} holds no saved policy (no {_META})")
        meta: dict[str, Any] = json.loads((directory / _META).read_text())
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{directory}: policy format {meta.get('format_version')!r} is not {FORMAT_VERSION}")
        config = BCRNNConfig.from_json(meta["config"])
        if device is not None:
            config = config.replace(device=device)
        normalizer = None
        if config.normalize_obs:
            arrays = np.load(directory / _NORMALIZER)
            normalizer = Normalizer(arrays["mean"], arrays["std"])
        network = BCRNNNetwork(config, sum(meta["obs_widths"].values()), int(meta["action_dim"]))
        network.load_state_dict(torch.load(directory / _WEIGHTS, map_location="cpu", weights_only=True))
        policy = cls(config, meta["obs_widths"], int(meta["action_dim"]), normalizer, network)
        policy.network.eval()
        policy.history = list(meta.get("history", []))
        return policy


def train_policy(demos: Sequence[Demo], config: BCRNNConfig | None = None, *,
                 progress: ProgressFn | None = None) -> BCRNNPolicy:
    """A BC-RNN policy trained on `demos` (obs normalised with their statistics)."""
    return BCRNNPolicy.untrained(demos, config).fit(demos, progress=progress)


def load_training_demos(path: str | os.PathLike, *, filter_key: str | None = None,
                        demos: Sequence[str] | None = None, obs_keys: Sequence[str]) -> list[Demo]:
    """The demos of a filter key, or of a list of names, or all; ValueError (DemoFileError) naming the problem.

    A list is read in the file's (numeric) order, whatever order it came in: a policy depends on which demos it
    trains on, not on how a ranking happened to order them (the same set and seed give the same policy)."""
    if demos is not None:
        if not list(demos):
            raise ValueError("the list of demos to train on is empty")
        demos = sorted(dict.fromkeys(demos), key=demo_sort_key)
    return load_demos(path, filter_key=filter_key, demos=demos, obs_keys=obs_keys)


def train_from_file(path: str | os.PathLike, *, filter_key: str | None = None, demos: Sequence[str] | None = None,
                    config: BCRNNConfig | None = None, progress: ProgressFn | None = None) -> BCRNNPolicy:
    """Train on the demos of a robomimic file: a filter key's, a list of names, or all of them."""
    config = config or BCRNNConfig()
    chosen = load_training_demos(path, filter_key=filter_key, demos=demos, obs_keys=config.obs_keys)
    return train_policy(chosen, config, progress=progress)
