"""One member of L2D's ensemble: an encoder and a critic trained from one seed (stages 2 and 3 of section 4).

A member is trained from the labelled demos and the shared normalisation alone, with no reference to the model
that holds it, so members can train one after another or each in a process of its own (worker/l2d/ensemble.py)
and come out the same. Member 0 uses the config's seed, so an ensemble of one is the single model L2D has always
trained; the others get seeds derived from it, so the ensembles of two seeds share no member.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.contrastive import SegmentPool, TripletSampler, train_encoder
from worker.l2d.critic import QualityCritic, bradley_terry_loss
from worker.l2d.data import RANK, Demo, known_labels
from worker.l2d.encoder import SegmentEncoder
from worker.l2d.features import FeatureSpec, Normalizer
from worker.l2d.restyle import restyled_copies
from worker.l2d.segments import SegmentBank
from worker.l2d.tremor import with_tremor

StepFn = Callable[[float, str], None]  # (work done, member_work's units; message); raising stops training


@dataclass
class Member:
    """A trained encoder and critic, and the mean and spread of the critic's scores on the labelled demos'
    segments: an ensemble averages standardised scores, since each critic's scale and offset are arbitrary."""

    encoder: SegmentEncoder
    critic: QualityCritic
    offset: float = 0.0
    scale: float = 1.0
    history: dict[str, list[float]] = field(default_factory=dict)


def member_seed(seed: int, index: int) -> int:
    """Member `index`'s seed: the config's own for member 0, else one drawn from (seed, index)."""
    if index == 0:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] & 0x7FFFFFFF)


# What each part of a member's training costs beside one contrastive step (3 x batch_size segments through the
# encoder and back), timed on a CPU with one thread; used only for progress, so that the time left is not read
# off critic steps that are fifty times cheaper than the contrastive steps before them.
CRITIC_STEP_COST = 0.02  # a critic step on the frozen encoder's cached embeddings
END_TO_END_CRITIC_STEP_COST = 0.35  # a critic step that also trains the encoder
POOL_SEGMENT_COST = 0.32  # embedding one pooled segment (forward only), against one segment of a contrastive step


def member_work(config: L2DConfig) -> float:
    """One member's training in contrastive steps' worth of work, for progress."""
    return _critic_start(config) + config.critic_steps * _critic_step_cost(config)


def _critic_start(config: L2DConfig) -> float:
    """The work done when the critic's first step begins: the contrastive stage and the pool's embedding."""
    contrastive = config.contrastive_steps * (config.use_s1 or config.use_s2)
    if config.train_encoder_with_critic:
        return contrastive
    return contrastive + config.num_segments * POOL_SEGMENT_COST / (3 * config.batch_size)


def _critic_step_cost(config: L2DConfig) -> float:
    return END_TO_END_CRITIC_STEP_COST if config.train_encoder_with_critic else CRITIC_STEP_COST


def build_networks(config: L2DConfig, width: int, device: torch.device) -> tuple[SegmentEncoder, QualityCritic]:
    """Freshly initialised encoder and critic, seeded by `config.seed`."""
    torch.manual_seed(config.seed)
    encoder = SegmentEncoder(width, config.hidden_size, config.embedding_size, config.attention_heads,
                             config.precision)
    return encoder.to(device), QualityCritic(config.embedding_size).to(device)


def train_member(config: L2DConfig, labeled: Sequence[Demo], normalizer: Normalizer, device: torch.device,
                 progress: StepFn | None = None) -> Member:
    """The contrastive stage, then the Bradley-Terry critic (with the synthetic tremor pairs), from `config.seed`."""
    spec = FeatureSpec.of(config)
    rng = np.random.default_rng(config.seed)
    # the labelled demos, and their restyled copies with the same labels (an own stream: other draws stay put)
    training = list(labeled) + restyled_copies(labeled, config.style_copies, config.tremor_key, config.style_speed,
                                               config.style_tremor, config.tremor_correlation,
                                               np.random.default_rng([config.seed, 2]))
    labels = known_labels(training)
    bank = SegmentBank([spec.build(d, normalizer) for d in training], config.segment_length)
    encoder, critic = build_networks(config, bank.width, device)

    def report(done: float, message: str) -> None:
        if progress:
            progress(done, message)

    # S1 / S2 triplets shape the latent space
    sampler = TripletSampler(bank, labels, config, rng)
    history = {"contrastive": train_encoder(encoder, sampler, config, device, progress=report)}
    start, cost = _critic_start(config), _critic_step_cost(config)
    # the quality critic, Bradley-Terry on segment pairs from sets A > B (and clean > trembling copy)
    pool = SegmentPool(bank, labels, config.num_segments, rng)
    trembling = None
    if config.tremor_pairs > 0:
        shaky = with_tremor(training, config.tremor_key, config.tremor_scale, config.tremor_correlation,
                            np.random.default_rng([config.seed, 1]))  # its own stream: other draws stay put
        trembling = SegmentBank([spec.build(d, normalizer) for d in shaky], config.segment_length)
    history["critic"] = _train_critic(encoder, critic, config, device, bank, pool, trembling, rng,
                                      lambda n, m: report(start + n * cost, m))
    return Member(encoder, critic, history=history)


def _train_critic(encoder: SegmentEncoder, critic: QualityCritic, cfg: L2DConfig, device: torch.device,
                  bank: SegmentBank, pool: SegmentPool, trembling: SegmentBank | None, rng: np.random.Generator,
                  report: StepFn) -> list[float]:
    """Bradley-Terry on pooled segment pairs from sets A > B; with `trembling` (the labelled demos with
    tremor added, frame for frame), each batch also ranks pooled segments above their trembling copies."""
    pairs = [(a, b) for a in pool.by_label for b in pool.by_label if RANK[a] < RANK[b]]
    tremor_rows = round(cfg.tremor_pairs * cfg.batch_size) if trembling is not None else 0
    end_to_end = cfg.train_encoder_with_critic
    parameters = list(critic.parameters()) + (list(encoder.parameters()) if end_to_end else [])
    optimizer = torch.optim.Adam(parameters, lr=cfg.learning_rate)

    def embed(source: SegmentBank, demos: np.ndarray, starts: np.ndarray) -> torch.Tensor:
        return encoder(torch.from_numpy(source.cut(demos, starts)).to(device))

    if not end_to_end:  # the encoder is frozen: embed the pool (and its trembling copy) once
        embedded = _embed_all(encoder, bank, pool, device)
        embedded_trembling = (_embed_all(encoder, trembling, pool, device) if tremor_rows and trembling is not None
                              else None)
        index_of = {label: torch.from_numpy(idx) for label, idx in pool.by_label.items()}
    losses = []
    for step in range(cfg.critic_steps):
        which = rng.integers(len(pairs), size=cfg.batch_size)
        better_rows, worse_rows = [], []
        for k, (a, b) in enumerate(pairs):
            n = int((which == k).sum())
            if n:
                better_rows.append((a, n))
                worse_rows.append((b, n))
        if end_to_end:
            encoder.train()
            better = torch.cat([embed(bank, *pool.draw(a, n, rng)) for a, n in better_rows])
            worse = torch.cat([embed(bank, *pool.draw(b, n, rng)) for b, n in worse_rows])
        else:
            better = torch.cat([embedded[index_of[a][rng.integers(len(index_of[a]), size=n)]]
                                for a, n in better_rows])
            worse = torch.cat([embedded[index_of[b][rng.integers(len(index_of[b]), size=n)]]
                               for b, n in worse_rows])
        critic.train()
        loss = bradley_terry_loss(critic(better), critic(worse), cfg.label_noise)
        if tremor_rows and trembling is not None:  # tremor_rows is 0 without trembling copies
            picks = rng.integers(len(pool.demos), size=tremor_rows)
            if end_to_end:
                demos, starts = pool.demos[picks], pool.starts[picks]
                clean, shaky = embed(bank, demos, starts), embed(trembling, demos, starts)
            else:
                assert embedded_trembling is not None  # embedded with the pool, above
                clean, shaky = embedded[picks], embedded_trembling[picks]
            loss = loss + bradley_terry_loss(critic(clean), critic(shaky), cfg.label_noise)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if step % 50 == 0 or step == cfg.critic_steps - 1:
            report(step + 1, f"critic step {step + 1}/{cfg.critic_steps}, loss {losses[-1]:.3f}")
    return losses


@torch.no_grad()
def _embed_all(encoder: SegmentEncoder, bank: SegmentBank, pool: SegmentPool, device: torch.device) -> torch.Tensor:
    """Embeddings of every pooled segment, cut from `bank`, in pool order (for a frozen encoder)."""
    encoder.eval()
    segments = bank.cut(pool.demos, pool.starts)
    return torch.cat([encoder(torch.from_numpy(segments[i:i + 2048]).to(device))
                      for i in range(0, len(segments), 2048)])
