"""The two learned baselines of the paper, built from L2D's own parts so they differ only where stated.

- Preference (a T-REX-style adaptation): the Bradley-Terry critic trained end to end on raw segments; no
  contrastive stage, no position encoding, no synthetic tremor pairs, one model rather than an ensemble. This is
  also the first row of the ablation (Table 1).
- Contrastive (after Du et al.): the triplet encoder trained on quality sets (S1), demos scored by the cosine
  similarity of their segment embeddings to the good set's mean embedding; no critic, no GMM.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.contrastive import TripletSampler, train_encoder
from worker.l2d.data import RANK, Demo, DemoScore, ProgressFn, WholeDemoScores, labels_of
from worker.l2d.encoder import SegmentEncoder
from worker.l2d.features import FeatureSpec, Normalizer
from worker.l2d.pipeline import L2D, check_labels, resolve_device, with_cpu_threads
from worker.l2d.segments import SegmentBank, scoring_starts


def preference_config(config: L2DConfig | None = None) -> L2DConfig:
    return (config or L2DConfig()).replace(use_s1=False, use_s2=False, position_encoding=False,
                                           train_encoder_with_critic=True, tremor_pairs=0.0,
                                           ensemble_size=1, task_cues=False, propagation=0.0)


class PreferenceRanker(L2D):
    name = "preference"

    def __init__(self, config: L2DConfig | None = None):
        super().__init__(preference_config(config))


class ContrastiveRanker(WholeDemoScores):
    name = "contrastive"

    def __init__(self, config: L2DConfig | None = None):
        self.config = (config or L2DConfig()).replace(use_s1=True, use_s2=False, position_encoding=False)
        self.spec = FeatureSpec.of(self.config)
        self.device = resolve_device(self.config.device)
        self.encoder: SegmentEncoder | None = None
        self.normalizer: Normalizer | None = None
        self.prototype: torch.Tensor | None = None

    @with_cpu_threads
    def fit(self, labeled: Sequence[Demo], *, progress: ProgressFn | None = None) -> ContrastiveRanker:
        cfg = self.config
        seen = check_labels(labels_of(labeled), cfg.min_demos_per_level)
        rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.normalizer = Normalizer.fit([self.spec.raw(d) for d in labeled])
        features = [self.spec.build(d, self.normalizer) for d in labeled]
        bank = SegmentBank(features, cfg.segment_length)
        self.encoder = SegmentEncoder(bank.width, cfg.hidden_size, cfg.embedding_size, cfg.attention_heads)
        self.encoder.to(self.device)
        sampler = TripletSampler(bank, [d.label for d in labeled], cfg, rng)
        report = (lambda n, m: progress(n / cfg.contrastive_steps, m)) if progress else None
        train_encoder(self.encoder, sampler, cfg, self.device, progress=report)
        best = min(seen, key=RANK.__getitem__)
        good = [d for d in labeled if d.label == best]
        self.prototype = torch.nn.functional.normalize(self._embeddings(good).mean(dim=0), dim=0)
        return self

    @torch.no_grad()
    def _embeddings(self, demos: Sequence[Demo]) -> torch.Tensor:
        self.encoder.eval()
        chunks = []
        for demo in demos:
            f = self.spec.build(demo, self.normalizer)
            bank = SegmentBank([f], self.config.segment_length)
            starts = scoring_starts(len(f), self.config.segment_length, self.config.gmm_segments_factor)
            segments = torch.from_numpy(bank.cut(np.zeros(len(starts), dtype=np.int64), starts)).to(self.device)
            chunks.append(torch.nn.functional.normalize(self.encoder(segments), dim=1))
        return torch.cat(chunks)

    @with_cpu_threads
    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        if self.prototype is None:
            raise RuntimeError("the model is not trained: call fit() first")
        out = []
        for demo in demos:
            similarity = self._embeddings([demo]) @ self.prototype
            out.append(DemoScore(demo.name, float(similarity.mean())))
        return out
