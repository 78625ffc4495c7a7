"""The contrastive stage: triplets for the encoder (section 4, "Extracting Behavior Feature ...").

- S1, arbitrary sampling from specific quality sets: anchor and positive from two different demos of one
  quality set, negative from a demo of another set.
- S2, specific segment sampling from arbitrary quality sets: anchor and positive are both initial (or both
  final) segments of two demos of any quality, since how a task starts and ends says little about quality;
  the negative is a segment from elsewhere in any demo. S2 segments are time-warped.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from worker.l2d.config import L2DConfig
from worker.l2d.segments import SegmentBank
from worker.l2d.timewarp import warp_positions


class SegmentPool:
    """A fixed pool of (demo, start) segments per quality set: the paper's `discriminator_num_segments`."""

    def __init__(self, bank: SegmentBank, labels: Sequence[str], size: int, rng: np.random.Generator):
        self.labels = np.asarray(labels)
        self.demos = rng.integers(0, len(bank), size=size)
        self.starts = bank.random_starts(self.demos, rng)
        # sorted: iterating a set of strings changes order with the hash seed, and with it every draw after
        self.by_label = {label: np.flatnonzero(self.labels[self.demos] == label)
                         for label in sorted(set(labels))}
        self.by_label = {label: idx for label, idx in self.by_label.items() if len(idx)}

    def draw(self, label: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """`n` pooled segments of quality set `label`: (demos, starts)."""
        picks = rng.choice(self.by_label[label], size=n)
        return self.demos[picks], self.starts[picks]


@dataclass
class Triplets:
    """Index form of a batch of triplets: which demo and start for anchor, positive, negative."""

    anchor: tuple[np.ndarray, np.ndarray]
    positive: tuple[np.ndarray, np.ndarray]
    negative: tuple[np.ndarray, np.ndarray]


class TripletSampler:
    def __init__(self, bank: SegmentBank, labels: Sequence[str], config: L2DConfig, rng: np.random.Generator):
        self.bank, self.config, self.rng = bank, config, rng
        self.labels = np.asarray(labels)
        self.sets = {label: np.flatnonzero(self.labels == label) for label in sorted(set(labels))}
        # S1 needs a set with two demos (anchor, positive) and another set for the negative.
        self.anchor_sets = [label for label, demos in self.sets.items() if len(demos) >= 2]
        if not self.anchor_sets or len(self.sets) < 2:
            raise ValueError("S1 needs two quality sets, one of them with at least two demos")

    def _two_distinct(self, pool: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        first = self.rng.choice(pool, size=n)
        second = self.rng.choice(pool, size=n)
        clash = first == second
        while clash.any():  # redraw until anchor and positive come from different demos
            second[clash] = self.rng.choice(pool, size=int(clash.sum()))
            clash = first == second
        return first, second

    def s1(self, n: int) -> Triplets:
        rng = self.rng
        chosen = rng.choice(self.anchor_sets, size=n)
        anchor = np.empty(n, dtype=np.int64)
        positive = np.empty(n, dtype=np.int64)
        negative = np.empty(n, dtype=np.int64)
        for label in sorted(set(chosen)):  # sorted: set order changes with the hash seed
            rows = np.flatnonzero(chosen == label)
            anchor[rows], positive[rows] = self._two_distinct(self.sets[label], len(rows))
            others = np.flatnonzero(self.labels != label)
            negative[rows] = rng.choice(others, size=len(rows))
        bank = self.bank
        return Triplets(
            (anchor, bank.random_starts(anchor, rng)),
            (positive, bank.random_starts(positive, rng)),
            (negative, bank.random_starts(negative, rng)),
        )

    def s2(self, n: int) -> Triplets:
        rng, bank, cfg = self.rng, self.bank, self.config
        everyone = np.arange(len(bank))
        anchor, positive = self._two_distinct(everyone, n) if len(bank) > 1 else (everyone.repeat(n),) * 2
        initial = rng.random(n) < 0.5
        a_start = np.where(initial, bank.initial_starts(anchor, cfg.initial_segment_length, rng),
                           bank.final_starts(anchor, cfg.final_segment_length, rng))
        p_start = np.where(initial, bank.initial_starts(positive, cfg.initial_segment_length, rng),
                           bank.final_starts(positive, cfg.final_segment_length, rng))
        negative = rng.choice(everyone, size=n)
        margin = max(cfg.initial_segment_length, cfg.final_segment_length)
        return Triplets((anchor, a_start), (positive, p_start), (negative, bank.middle_starts(negative, margin, rng)))

    def tensors(self, triplets: Triplets, warp: bool, device: torch.device) -> list[torch.Tensor]:
        out = []
        for demos, starts in (triplets.anchor, triplets.positive, triplets.negative):
            positions = None
            if warp and self.config.time_warp > 0:
                positions = warp_positions(len(demos), self.bank.length, self.config.time_warp, self.rng)
            out.append(torch.from_numpy(self.bank.cut(demos, starts, positions)).to(device))
        return out


def train_encoder(encoder: nn.Module, sampler: TripletSampler, config: L2DConfig, device: torch.device,
                  progress: Callable[[int, str], None] | None = None) -> list[float]:
    """Triplet-margin training of the encoder on S1 and/or S2 batches; returns the loss per step.

    `progress(steps_done, message)` is called every few steps; raising from it stops training there.
    """
    strategies = [name for name, on in (("s1", config.use_s1), ("s2", config.use_s2)) if on]
    if not strategies or config.contrastive_steps == 0:
        return []
    optimizer = torch.optim.Adam(encoder.parameters(), lr=config.contrastive_learning_rate)
    loss_fn = nn.TripletMarginLoss(margin=config.triplet_margin)
    share = config.batch_size // len(strategies)
    losses = []
    encoder.train()
    for step in range(config.contrastive_steps):
        batches = []  # anchor, positive, negative of each strategy in turn
        for name in strategies:
            triplets = sampler.s1(share) if name == "s1" else sampler.s2(share)
            batches += sampler.tensors(triplets, warp=name == "s2", device=device)
        # one encoder pass over every segment of the step (each segment is still encoded on its own);
        # bench/l2d_threads.py finds it about as fast as six narrow passes
        embedded = encoder(torch.cat(batches)).split([len(b) for b in batches])
        loss = sum(loss_fn(*embedded[i:i + 3]) for i in range(0, len(embedded), 3))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if progress and (step % 25 == 0 or step == config.contrastive_steps - 1):
            progress(step + 1, f"contrastive step {step + 1}/{config.contrastive_steps}, loss {losses[-1]:.3f}")
    return losses
