"""A demo's final score from the critic's and the task cues' evidence, pooled over the demos ranked with it.

Three steps, each a departure from the paper switched by a scoring field of L2DConfig (SCORING_FIELDS):
1. `task_cues`: the label-weighted task cues (cues.py) join the critic's score, each standardised over the
   demos ranked. With `cue_spread`, each cue's spread over a demo's style neighbours joins the cues
   (`cue_spread`): skill shows in how often a person's faults come, style in the level of their cues.
2. `critic_gate`: the critic (and, in step 3, the labels) count only as far as the ranked demos resemble the
   labelled ones. The critic learns the labelled people's style as readily as their quality (with one person
   per level nothing in the labels tells the two apart), so it ranks people it has seen well and new people by
   whom they move like: on the zoo an okay person with the labelled expert's style came first. How new the
   ranked people are is read from style signatures (`novelty`): about 1 where the ranked demos sit among
   labelled demos of the same people, well above 1 where they are other people's.
3. `propagation`: scores spread over style neighbours (propagation.py); with `anchor_labels`, the labelled
   demos join the graph held at their labels, their edges weighted as the critic is in step 2, so labels
   spread to ranked demos of labelled people and not to new people who move like them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.neighbors import NearestNeighbors

from worker.l2d.cues import CueWeights, position_key, task_cues
from worker.l2d.data import LABELS, RANK, Demo
from worker.l2d.propagation import propagate, signatures_of, standardised, standardised_columns

NOVELTY_NEIGHBOURS = 3
# A demo's spread cues are read over it and this many style neighbours: under half of one person's demos in a
# zoo world (20 each), so the neighbourhood stays within one person.
SPREAD_NEIGHBOURS = 8
# The critic's weight falls from 1 at this novelty to 0 at the next: between the zoo's familiar split (ranked
# demos of labelled people) and its unseen one (bench/zoo.py prints both splits' novelty).
FAMILIAR_NOVELTY, NEW_NOVELTY = 1.05, 1.25


def novelty(signatures: np.ndarray, labeled_signatures: np.ndarray) -> float:
    """Median over the ranked demos of: mean distance to the nearest labelled demos / mean distance to the
    nearest other ranked demos (NOVELTY_NEIGHBOURS each, standardised signatures). 1 where ranked demos are
    labelled people's; above 1 where they are other people's. 1 when it cannot be measured."""
    if len(signatures) < 2 or len(labeled_signatures) < 1:
        return 1.0
    z = standardised_columns(np.concatenate([signatures, labeled_signatures]))
    ranked, labeled = z[: len(signatures)], z[len(signatures):]
    k_ranked = min(NOVELTY_NEIGHBOURS, len(ranked) - 1)
    to_ranked, _ = NearestNeighbors(n_neighbors=k_ranked + 1).fit(ranked).kneighbors(ranked)
    to_labeled, _ = NearestNeighbors(n_neighbors=min(NOVELTY_NEIGHBOURS, len(labeled))).fit(labeled).kneighbors(
        ranked)
    among = to_ranked[:, 1:].mean(axis=1)  # the first is the demo itself
    ratio = to_labeled.mean(axis=1) / np.maximum(among, 1e-12)
    return float(np.median(ratio))


def critic_weight(novelty_value: float) -> float:
    """1 for familiar people, 0 for new ones, linear between."""
    return float(np.clip((NEW_NOVELTY - novelty_value) / (NEW_NOVELTY - FAMILIAR_NOVELTY), 0.0, 1.0))


def cue_spread(cues: np.ndarray, signatures: np.ndarray, neighbours: int = SPREAD_NEIGHBOURS) -> np.ndarray:
    """Minus the interquartile range of each cue over a demo and its `neighbours` nearest in style (among the
    demos given): how much what the cue measures varies among that person's demos. Higher is better.

    Why: a person's style sets the level of many cues (a slow person's demos are long, a meandering one's paths
    roundabout), but their style is the same in every demo, while faults come and go from demo to demo at a rate
    that is the person's skill. So the spread of a cue over one person's demos tells their skill apart from
    their style; its level alone does not."""
    cues = np.asarray(cues, dtype=float)
    if len(cues) < 2:
        return np.zeros_like(cues)
    k = min(neighbours, len(cues) - 1)
    z = standardised_columns(signatures)
    _, nearest = NearestNeighbors(n_neighbors=k + 1).fit(z).kneighbors(z)  # each demo first, then its neighbours
    upper, lower = np.percentile(cues[nearest], [75, 25], axis=1)
    return lower - upper


@dataclass
class LabelledEvidence:
    """What scoring needs from the labelled demos: the labels' weights of the task cues (alone, and with each
    cue's spread over style neighbours beside it), the labelled demos' style signatures and their labels. Models
    saved before a part existed load without it (None), and scoring does without."""

    cue_weights: CueWeights | None
    spread_weights: CueWeights | None
    styles: np.ndarray | None
    labels: list[str]

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {}
        for prefix, weights in (("cue_", self.cue_weights), ("spread_", self.spread_weights)):
            if weights is not None:
                arrays.update({prefix + k: v for k, v in weights.to_arrays().items()})
        if self.styles is not None:
            arrays["labeled_styles"] = self.styles
            arrays["labeled_ranks"] = np.array([RANK[label] for label in self.labels])
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> LabelledEvidence:
        def weights(prefix: str) -> CueWeights | None:
            if prefix + "weights" not in arrays:
                return None
            return CueWeights.from_arrays({k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})

        styles = arrays.get("labeled_styles")
        labels = [LABELS[int(rank)] for rank in arrays["labeled_ranks"]] if styles is not None else []
        return cls(weights("cue_"), weights("spread_"), styles, labels)


def fit_evidence(labeled: Sequence[Demo], obs_keys: Sequence[str]) -> LabelledEvidence:
    hand, labels = position_key(obs_keys), [d.label for d in labeled]
    cues, styles = np.array([task_cues(d, hand) for d in labeled]), signatures_of(labeled, hand)
    return LabelledEvidence(CueWeights.fit(cues, labels), CueWeights.fit(np.c_[cues, cue_spread(cues, styles)], labels),
                            styles, labels)


def combine(config, demos: Sequence[Demo], critic: np.ndarray, evidence: LabelledEvidence | None) -> np.ndarray:
    """Final scores of `demos` (ranked together) from their critic scores, as `config`'s scoring fields ask."""
    critic = np.asarray(critic, dtype=float)
    evidence = evidence or LabelledEvidence(None, None, None, [])
    spread = config.cue_spread and evidence.spread_weights is not None
    weights = evidence.spread_weights if spread else evidence.cue_weights
    cues = config.task_cues and weights is not None and bool(weights.weights.any())
    if not (cues or config.propagation > 0):
        return critic
    hand = position_key(config.obs_keys)
    styles = signatures_of(demos, hand)
    labeled_styles = evidence.styles
    combined = standardised(critic)
    familiar = 1.0  # how surely the ranked demos are labelled people's
    if config.critic_gate and labeled_styles is not None:
        familiar = critic_weight(novelty(styles, labeled_styles))
    if cues:
        values = np.array([task_cues(d, hand) for d in demos])
        if spread:
            values = np.c_[values, cue_spread(values, styles)]
        combined = familiar * combined + standardised(weights(values))
    if config.propagation > 0:
        anchored = config.anchor_labels and labeled_styles is not None and familiar > 0
        combined = propagate(combined, styles, beta=config.propagation, neighbours=config.neighbours,
                             anchors=(labeled_styles, evidence.labels) if anchored else None,
                             anchor_weight=familiar)
    return combined
