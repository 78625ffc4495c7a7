"""The quality critic Q: embedding -> scalar, trained with the Bradley-Terry pairwise loss (section 4).

For segments a from a better set and b from a worse one, P(a > b) = sigmoid(Q(a) - Q(b)). As in T-REX, the
preference label is taken to be wrong with probability `label_noise`, which keeps Q from growing without bound
on pairs it already orders.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class QualityCritic(nn.Module):
    def __init__(self, embedding_size: int = 12, hidden_size: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(embedding_size, hidden_size), nn.ReLU(), nn.Linear(hidden_size, hidden_size), nn.ReLU(),
            nn.Linear(hidden_size, 1),
        )

    def forward(self, embeddings: torch.Tensor) -> torch.Tensor:
        """(B, E) -> (B,) quality scores."""
        return self.net(embeddings).squeeze(-1)


def bradley_terry_loss(better: torch.Tensor, worse: torch.Tensor, label_noise: float) -> torch.Tensor:
    """Mean cross-entropy of "better beats worse" with the label flipped at rate `label_noise`."""
    margin = better - worse
    return -((1 - label_noise) * F.logsigmoid(margin) + label_noise * F.logsigmoid(-margin)).mean()
