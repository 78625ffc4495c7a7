"""Scoring demos with a trained encoder, critic and GMM (section 4, "Estimating Quality of Unseen ...").

Each demo is cut into ceil(T / L1 * k) evenly spaced segments; each segment gets a critic score and the label
of its GMM component. The paper's demo score (`fraction_good`) is the share of its segments labelled `good` (the
best label known), with the mean critic score breaking ties. The figure-2 variant (`rank_gmm`) instead fits a
second GMM over each demo's mean and variance of segment ranks.

Discern ranks by the mean critic score (`mean_critic`, the default), still reporting the share of good segments
and the majority label. The share counts segments above a boundary the GMM drew on the known demonstrators'
scores; people the model has not seen score a little lower or higher as a whole, and then nearly all or none
of their segments cross it. On generated Lift's unseen split no unseen demo had a single good segment, so the
ranking was the tie-break alone; the mean orders demos whatever such a shift (bench/results/paper_*.md).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import torch
from torch import nn

from worker.l2d.data import RANK, DemoScore, SegmentScores
from worker.l2d.gmm import QualityGMM
from worker.l2d.member import Member
from worker.l2d.segments import SegmentBank, scoring_starts


@torch.no_grad()
def critic_scores(encoder: nn.Module, critic: nn.Module, segments: np.ndarray, device: torch.device,
                  chunk: int = 1024) -> np.ndarray:
    """Critic scores of (N, L, D) segments, in chunks to bound memory."""
    encoder.eval()
    critic.eval()
    out = [critic(encoder(torch.from_numpy(segments[i:i + chunk]).to(device))).cpu().numpy()
           for i in range(0, len(segments), chunk)]
    return np.concatenate(out) if out else np.zeros(0, dtype=np.float32)


def ensemble_scores(members: Sequence[Member], segments: np.ndarray, device: torch.device) -> np.ndarray:
    """The members' mean standardised critic score of each segment."""
    return np.mean([(critic_scores(m.encoder, m.critic, segments, device) - m.offset) / m.scale
                    for m in members], axis=0).astype(np.float32)


def scoring_segments(features: Sequence[np.ndarray], segment_length: int,
                     factor: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Every scoring segment of every demo, (N, L, D), and each demo's segment starts."""
    bank = SegmentBank(features, segment_length)
    starts = [scoring_starts(len(f), segment_length, factor) for f in features]
    demo_index = np.concatenate([np.full(len(s), i) for i, s in enumerate(starts)])
    return bank.cut(demo_index, np.concatenate(starts)), starts


class SegmentLabeller(Protocol):
    """What labels segments by their scores: the fitted GMM, or a stand-in before there is one."""

    def assign(self, values: np.ndarray) -> list[str]: ...


def timelines(names: Sequence[str], features: Sequence[np.ndarray], members: Sequence[Member], gmm: SegmentLabeller,
              segment_length: int, factor: float, device: torch.device) -> list[SegmentScores]:
    """Score every scoring segment of every demo."""
    segments, starts = scoring_segments(features, segment_length, factor)
    scores = ensemble_scores(members, segments, device)
    labels = gmm.assign(scores) if len(scores) else []
    out, at = [], 0
    for name, f, s in zip(names, features, starts):
        n = len(s)
        out.append(SegmentScores(name, s, np.minimum(s + segment_length, len(f)), scores[at:at + n], labels[at:at + n]))
        at += n
    return out


def best_label(gmm: QualityGMM) -> str:
    return min(gmm.component_labels, key=RANK.__getitem__)


# Weight of the mean critic score inside a demo's score. Fractions of different demos differ by at least
# 1 / (segments of the longest demo), far more than this, so the mean only orders demos of equal fraction.
TIE_WEIGHT = 1e-4


def _verdicts(lines: Sequence[SegmentScores], gmm: QualityGMM) -> list[tuple[float, float, str]]:
    """Per demo: share of segments labelled good, mean critic score, majority label."""
    good = best_label(gmm)
    return [(float(np.mean([label == good for label in line.labels])), float(np.mean(line.critic)),
             Counter(line.labels).most_common(1)[0][0]) for line in lines]


def fraction_good_scores(lines: Sequence[SegmentScores], gmm: QualityGMM) -> list[DemoScore]:
    """Score = share of segments labelled good, plus the mean critic score squashed to (0, TIE_WEIGHT).

    One number then orders demos exactly as "fraction good, ties broken by mean critic score" does, which is
    what a caller sorting on `score` (or an ROC-AUC over it) needs.
    """
    return [DemoScore(line.demo, fraction + TIE_WEIGHT / (1.0 + np.exp(-mean)), fraction, majority,
                      tiebreak=mean, mean_critic=mean)
            for line, (fraction, mean, majority) in zip(lines, _verdicts(lines, gmm))]


def mean_critic_scores(lines: Sequence[SegmentScores], gmm: QualityGMM) -> list[DemoScore]:
    """Score = mean critic score of the demo's segments; the share of good segments breaks ties."""
    return [DemoScore(line.demo, mean, fraction, majority, tiebreak=fraction, mean_critic=mean)
            for line, (fraction, mean, majority) in zip(lines, _verdicts(lines, gmm))]


def rank_features(lines: Sequence[SegmentScores], reference: np.ndarray) -> np.ndarray:
    """(n_demos, 2): mean and variance of each demo's segment ranks among the known demos' segment scores."""
    reference = np.sort(reference)
    rows = []
    for line in lines:
        ranks = np.searchsorted(reference, line.critic) / max(len(reference), 1)
        rows.append([ranks.mean(), ranks.var()])
    return np.asarray(rows)


def rank_gmm_scores(lines: Sequence[SegmentScores], segment_gmm: QualityGMM, demo_gmm: QualityGMM,
                    reference: np.ndarray) -> list[DemoScore]:
    features = rank_features(lines, reference)
    good = best_label(demo_gmm)
    probability = demo_gmm.probability(features, good)
    predicted = demo_gmm.assign(features)
    fractions = fraction_good_scores(lines, segment_gmm)
    return [DemoScore(line.demo, float(p), frac.fraction_good, label, tiebreak=float(f[0]))
            for line, p, label, frac, f in zip(lines, probability, predicted, fractions, features)]
