"""The temporal encoder E: a segment (L, D) -> an embedding of size 12 (section 4 and appendix table).

An LSTM reads the segment frame by frame; a self-attention layer over its outputs, read out through a learned
CLS token, lets the whole segment inform one summary; an MLP maps that to the embedding.

With one attention layer only the CLS token's output is used, so only its query row is computed: the result
is the same as a full transformer layer's CLS output, at O(L) instead of O(L^2) cost, which is what makes
training fit in minutes on a CPU.

`precision="bfloat16"` runs the forward pass (and so its backward) under torch's bfloat16 autocast and hands back
float32 embeddings, so losses, the critic and everything after stay in float32. Where the hardware has bfloat16
matrix units (Intel AMX or AVX512-BF16 on a CPU, any recent CUDA GPU) this roughly halves a training step.
Elsewhere torch's oneDNN has no bfloat16 LSTM at all ("could not create a primitive descriptor", seen on an
AVX2-only AMD EPYC), so there the encoder computes in float32 (its weights are float32 either way): a model
trained in bfloat16 still scores on such a machine, and `L2D.fit` refuses to train one there.
"""

from __future__ import annotations

from functools import cache

import torch
from torch import nn

from worker.l2d.config import PRECISIONS


def bfloat16_is_fast(device: torch.device) -> bool:
    """Whether `device` has bfloat16 matrix units: a CUDA device that supports bfloat16, or a CPU with AMX or
    AVX512-BF16 (torch's oneDNN uses them for the LSTM and the linear layers). Asked once per kind of device."""
    return _bfloat16_units(device.type)


@cache
def _bfloat16_units(device_type: str) -> bool:
    if device_type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device_type != "cpu":
        return False
    supported = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)  # torch's own check, not public
    return bool(torch.backends.mkldnn.is_available() and supported is not None and supported())


class SegmentEncoder(nn.Module):
    def __init__(self, input_size: int, hidden_size: int = 64, embedding_size: int = 12, heads: int = 4,
                 precision: str = "float32"):
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        self.precision = precision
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
        """(B, L, D) -> (B, embedding_size), in float32 whatever the precision (bfloat16 only where the device
        has it: see the module docstring)."""
        if self.precision == "bfloat16" and bfloat16_is_fast(segments.device):
            with torch.autocast(segments.device.type, dtype=torch.bfloat16):
                return self._embed(segments).float()
        return self._embed(segments)

    def _embed(self, segments: torch.Tensor) -> torch.Tensor:
        states, _ = self.lstm(segments)
        cls = self.cls.expand(len(segments), -1, -1)
        tokens = torch.cat([cls, states], dim=1)
        attended, _ = self.attention(cls, tokens, tokens, need_weights=False)
        summary = self.norm1(cls + attended)
        summary = self.norm2(summary + self.feed_forward(summary))
        return self.head(summary[:, 0])
