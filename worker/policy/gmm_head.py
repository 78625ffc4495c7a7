"""The GMM action head: a mixture of diagonal Gaussians over the action, one set of modes per time step.

Multi-human demos hold several ways of doing the same step; a single Gaussian averages them into an action no
one took, a mixture keeps them apart. As in robomimic's GMM actor, the means are squashed by tanh (actions lie in
[-1, 1]), the stds are softplus plus a floor (`min_std`), and the mode weights are free logits.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal


@dataclass
class GMMParams:
    """Mixture parameters: means and stds (..., modes, action_dim), logits (..., modes)."""

    means: torch.Tensor
    stds: torch.Tensor
    logits: torch.Tensor

    def distribution(self) -> MixtureSameFamily:
        return MixtureSameFamily(Categorical(logits=self.logits), Independent(Normal(self.means, self.stds), 1))

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """Log-likelihood of `actions` (..., action_dim) under the mixture, one value per leading index."""
        return self.distribution().log_prob(actions)

    def low_noise(self, std: float) -> GMMParams:
        """The same modes with every std set to `std`: robomimic's low-noise evaluation."""
        return GMMParams(self.means, torch.full_like(self.stds, std), self.logits)


class GMMHead(nn.Module):
    """Features (..., in_dim) -> the parameters of a `modes`-component mixture over `action_dim` actions."""

    def __init__(self, in_dim: int, action_dim: int, modes: int, min_std: float):
        super().__init__()
        self.action_dim, self.modes, self.min_std = action_dim, modes, min_std
        self.means = nn.Linear(in_dim, modes * action_dim)
        self.stds = nn.Linear(in_dim, modes * action_dim)
        self.logits = nn.Linear(in_dim, modes)

    def forward(self, features: torch.Tensor) -> GMMParams:
        shape = (*features.shape[:-1], self.modes, self.action_dim)
        means = torch.tanh(self.means(features)).reshape(shape)
        stds = (nn.functional.softplus(self.stds(features)) + self.min_std).reshape(shape)
        return GMMParams(means, stds, self.logits(features))
