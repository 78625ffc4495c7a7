"""The temporal encoder E: a segment (L, D) -> an embedding of size 12 (section 4 and appendix table).

An LSTM reads the segment frame by frame; a self-attention layer over its outputs, read out through a learned
CLS token, lets the whole segment inform one summary; an MLP maps that to the embedding.

With one attention layer only the CLS token's output is used, so only its query row is computed: the result
is the same as a full transformer layer's CLS output, at O(L) instead of O(L^2) cost, which is what makes
training fit in minutes on a CPU.
"""

from __future__ import annotations

import torch
from torch import nn


class SegmentEncoder(nn.Module):
    def __init__(self, input_size: int, hidden_size: int = 64, embedding_size: int = 12, heads: int = 4):
        super().__init__()
        self.lstm = nn.LSTM(input_size, hidden_size, batch_first=True)
        self.cls = nn.Parameter(torch.randn(1, 1, hidden_size) * 0.02)
        self.attention = nn.MultiheadAttention(hidden_size, heads, batch_first=True)
        self.norm1 = nn.LayerNorm(hidden_size)
        self.feed_forward = nn.Sequential(
            nn.Linear(hidden_size, 2 * hidden_size), nn.ReLU(), nn.Linear(2 * hidden_size, hidden_size)
        )
        self.norm2 = nn.LayerNorm(hidden_size)
        self.head = nn.Sequential(
            nn.Linear(hidden_size, hidden_size), nn.ReLU(), nn.Linear(hidden_size, embedding_size)
        )

    def forward(self, segments: torch.Tensor) -> torch.Tensor:
        """(B, L, D) -> (B, embedding_size)."""
        states, _ = self.lstm(segments)
        cls = self.cls.expand(len(segments), -1, -1)
        tokens = torch.cat([cls, states], dim=1)
        attended, _ = self.attention(cls, tokens, tokens, need_weights=False)
        summary = self.norm1(cls + attended)
        summary = self.norm2(summary + self.feed_forward(summary))
        return self.head(summary[:, 0])
