"""A demo's final score from the critic's and the task cues' evidence, pooled over the demos ranked with it.

Three steps, each a departure from the paper switched by a scoring field of L2DConfig (SCORING_FIELDS):
1. `task_cues`: the label-weighted task cues (cues.py) join the critic's score, each standardised over the
   demos ranked.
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

import numpy as np
from sklearn.neighbors import NearestNeighbors

from worker.l2d.cues import CueWeights, position_key, task_cues
from worker.l2d.data import Demo
from worker.l2d.propagation import propagate, signatures_of, standardised

NOVELTY_NEIGHBOURS = 3
# The critic's weight falls from 1 at this novelty to 0 at the next: between the zoo's familiar split (ranked
# demos of labelled people) and its unseen one (bench/zoo.py prints both splits' novelty).
FAMILIAR_NOVELTY, NEW_NOVELTY = 1.05, 1.25


def novelty(signatures: np.ndarray, labeled_signatures: np.ndarray) -> float:
    """Median over the ranked demos of: mean distance to the nearest labelled demos / mean distance to the
    nearest other ranked demos (NOVELTY_NEIGHBOURS each, standardised signatures). 1 where ranked demos are
    labelled people's; above 1 where they are other people's. 1 when it cannot be measured."""
    if len(signatures) < 2 or len(labeled_signatures) < 1:
        return 1.0
    both = np.concatenate([signatures, labeled_signatures])
    spread = both.std(axis=0)
    z = (both - both.mean(axis=0)) / np.where(spread > 0, spread, 1.0)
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


def fit_evidence(labeled: Sequence[Demo], obs_keys: Sequence[str]) -> tuple[CueWeights, np.ndarray, list[str]]:
    """What scoring needs from the labelled demos: the labels' cue weights, their style signatures, their labels."""
    hand, labels = position_key(obs_keys), [d.label for d in labeled]
    return CueWeights.fit(np.array([task_cues(d, hand) for d in labeled]), labels), signatures_of(labeled, hand), labels


def combine(config, demos: Sequence[Demo], critic: np.ndarray, cue_weights: CueWeights | None,
            labeled_styles: np.ndarray | None, labeled_labels: Sequence[str]) -> np.ndarray:
    """Final scores of `demos` (ranked together) from their critic scores, as `config`'s scoring fields ask."""
    critic = np.asarray(critic, dtype=float)
    cues = config.task_cues and cue_weights is not None and bool(cue_weights.weights.any())
    if not (cues or config.propagation > 0):
        return critic
    hand = position_key(config.obs_keys)
    styles = signatures_of(demos, hand)
    combined = standardised(critic)
    familiar = 1.0  # how surely the ranked demos are labelled people's
    if config.critic_gate and labeled_styles is not None:
        familiar = critic_weight(novelty(styles, labeled_styles))
    if cues:
        combined = familiar * combined + standardised(cue_weights(np.array([task_cues(d, hand) for d in demos])))
    if config.propagation > 0:
        anchored = config.anchor_labels and labeled_styles is not None and familiar > 0
        combined = propagate(combined, styles, beta=config.propagation, neighbours=config.neighbours,
                             anchors=(labeled_styles, labeled_labels) if anchored else None,
                             anchor_weight=familiar)
    return combined
