"""bench/scoring.py's arithmetic per segment, against the encoder's layers counted by hand."""

from __future__ import annotations

import torch

from bench.scoring import member_flops
from worker.l2d.config import L2DConfig
from worker.l2d.member import Member, build_networks


def test_a_segments_arithmetic_is_the_lstm_a_frame_plus_the_attention_a_token_plus_the_rest_once():
    config = L2DConfig()
    width, length, h, e = 58, config.segment_length, config.hidden_size, config.embedding_size
    encoder, critic = build_networks(config, width, torch.device("cpu"))
    lstm = 4 * h * (width + h) * length
    attention = 2 * h * h * (length + 1) + h * h + h * h + 2 * h * (length + 1)
    feed_forward, head, quality = 2 * h * 2 * h, h * h + h * e, e * 64 + 64 * 64 + 64
    expected = 2 * (lstm + attention + feed_forward + head + quality)
    assert member_flops(Member(encoder, critic), length) == expected
    # the LSTM is most of it: what any speed-up of scoring has to shrink
    assert 2 * lstm / expected > 0.75
