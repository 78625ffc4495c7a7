"""Training windows: every step of every demo starts a window of `horizon` steps, as robomimic samples them.

Windows that run past a demo's end are padded with its last step (robomimic's `pad_seq_length`); here the padded
steps are masked out of the loss, so the policy is not taught to repeat an action at the end of every demo. The
demos are laid end to end in one array with their padding, so a batch of windows is one gather.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from worker.l2d.data import Demo
from worker.l2d.features import Normalizer


def flat_obs(obs: dict[str, np.ndarray], keys: Sequence[str]) -> np.ndarray:
    """(T, D) float64: the obs keys side by side in `keys`' order, each flattened per step."""
    return np.concatenate([np.asarray(obs[key], dtype=np.float64).reshape(len(obs[key]), -1) for key in keys],
                          axis=1)


@dataclass
class Windows:
    obs: torch.Tensor  # (N, obs_dim) the demos end to end, each followed by horizon - 1 copies of its last step
    actions: torch.Tensor  # (N, action_dim)
    valid: torch.Tensor  # (N,) 1 on a demo's own steps, 0 on padding
    starts: torch.Tensor  # (W,) where each window begins in the arrays above
    horizon: int

    @classmethod
    def of(cls, demos: Sequence[Demo], keys: Sequence[str], normalizer: Normalizer | None, horizon: int,
           device: torch.device) -> Windows:
        obs_parts, action_parts, valid_parts, starts = [], [], [], []
        offset = 0
        for demo in demos:
            obs = flat_obs(demo.obs, keys)
            if normalizer is not None:
                obs = normalizer(obs)
            pad = horizon - 1
            obs_parts.append(np.concatenate([obs, np.repeat(obs[-1:], pad, axis=0)]))
            action_parts.append(np.concatenate([demo.actions, np.repeat(demo.actions[-1:], pad, axis=0)]))
            valid_parts.append(np.r_[np.ones(demo.length), np.zeros(pad)])
            starts.append(offset + np.arange(demo.length))
            offset += demo.length + pad

        def tensor(parts: list[np.ndarray]) -> torch.Tensor:
            return torch.as_tensor(np.concatenate(parts), dtype=torch.float32, device=device)

        return cls(tensor(obs_parts), tensor(action_parts), tensor(valid_parts),
                   torch.as_tensor(np.concatenate(starts), dtype=torch.long, device=device), horizon)

    def __len__(self) -> int:
        return len(self.starts)

    def batch(self, which: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Windows number `which` (B,) -> obs (B, H, D), actions (B, H, A), valid (B, H)."""
        index = self.starts[which][:, None] + torch.arange(self.horizon, device=self.starts.device)
        return self.obs[index], self.actions[index], self.valid[index]
