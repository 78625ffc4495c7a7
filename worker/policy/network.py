"""The BC-RNN network: normalised low-dim observations -> LSTM -> (optional MLP) -> GMM action head."""

from __future__ import annotations

import torch
from torch import nn

from worker.policy.config import BCRNNConfig
from worker.policy.gmm_head import GMMHead, GMMParams

LSTMState = tuple[torch.Tensor, torch.Tensor]


class BCRNNNetwork(nn.Module):
    def __init__(self, config: BCRNNConfig, obs_dim: int, action_dim: int):
        super().__init__()
        self.lstm = nn.LSTM(obs_dim, config.rnn_hidden_dim, config.rnn_num_layers, batch_first=True)
        layers: list[nn.Module] = []
        width = config.rnn_hidden_dim
        for size in config.actor_layer_dims:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        self.mlp = nn.Sequential(*layers)
        self.head = GMMHead(width, action_dim, config.gmm_num_modes, config.gmm_min_std)

    def forward(self, obs: torch.Tensor, state: LSTMState | None = None) -> tuple[GMMParams, LSTMState]:
        """obs (batch, time, obs_dim) -> the action mixture at every step, and the LSTM state after the last."""
        features, state = self.lstm(obs, state)
        return self.head(self.mlp(features)), state
