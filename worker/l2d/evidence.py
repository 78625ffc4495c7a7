"""A demo's final score from the critic's and the task cues' evidence, pooled over the demos ranked with it.

Three steps, each a departure from the paper switched by a scoring field of L2DConfig (SCORING_FIELDS):
1. `task_cues`: the label-weighted task cues (cues.py) join the critic's score, each standardised over the
   demos ranked, as measured or read against the same person's other demos (`cue_view`, CUE_VIEWS).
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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from sklearn.neighbors import NearestNeighbors

from worker.l2d.cues import CUES, EVENT_CUES, FIRST_CUES, PERMUTATIONS, CueWeights, position_key, task_cues
from worker.l2d.data import LABELS, RANK, Demo, known_labels
from worker.l2d.propagation import propagate, signatures_of, standardised, standardised_columns
from worker.l2d.style import current_signatures

if TYPE_CHECKING:
    from worker.l2d.config import L2DConfig

EVENTS = [CUES.index(name) for name in EVENT_CUES]
NOVELTY_NEIGHBOURS = 3
# A demo's cues are read against it and this many style neighbours (`cue_view`): under half of one person's
# demos in a zoo world (20 each), so the neighbourhood stays within one person.
SPREAD_NEIGHBOURS = 8
# The critic's weight falls from 1 at this novelty to 0 at the next: between the zoo's familiar split (ranked
# demos of labelled people, 0.92-1.05) and its unseen one (1.67-2.51), with room on both sides (bench/zoo.py
# prints both splits' novelty; on random signatures of one set of people it scattered up to 1.07).
FAMILIAR_NOVELTY, NEW_NOVELTY = 1.1, 1.4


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


def _style_neighbourhoods(cues: np.ndarray, signatures: np.ndarray) -> np.ndarray:
    """(demos, 1 + k, cues): each demo's cues and those of its k = SPREAD_NEIGHBOURS nearest in style among
    the demos given (standardised signatures)."""
    k = min(SPREAD_NEIGHBOURS, len(cues) - 1)
    z = standardised_columns(signatures)
    _, nearest = NearestNeighbors(n_neighbors=k + 1).fit(z).kneighbors(z)  # each demo first, then its neighbours
    return cues[nearest]


def cue_spread(cues: np.ndarray, signatures: np.ndarray) -> np.ndarray:
    """Minus the interquartile range of each cue over a demo's style neighbourhood: how much what the cue
    measures varies among that person's demos. Higher is better."""
    if len(cues) < 2:
        return np.zeros_like(cues)
    upper, lower = np.percentile(_style_neighbourhoods(cues, signatures), [75, 25], axis=1)
    return lower - upper


def cue_shortfall(cues: np.ndarray, signatures: np.ndarray) -> np.ndarray:
    """Each cue against the 80th percentile of its style neighbourhood: how far a demo falls short of that
    person's better demos (0 or below; higher is better)."""
    if len(cues) < 2:
        return np.zeros_like(cues)
    return cues - np.percentile(_style_neighbourhoods(cues, signatures), 80, axis=1)


def events_as_measured(cues: np.ndarray, signatures: np.ndarray) -> np.ndarray:
    """Counts of task events (EVENT_CUES) as measured, every other cue against the person's better demos
    (cue_shortfall). A clean demo makes one grasp and one lift whatever its pace or path, so an event count's
    level is the person's faults; time, path, smoothness and stops have a level that style sets, and only
    their shortfall from the person's best says how often the person errs. Read against the best, an event
    that a person makes in every demo (a habit: on the zoo, waving the object above its goal) would vanish."""
    values = cue_shortfall(cues, signatures)
    events = [i for i in EVENTS if i < cues.shape[1]]  # a model saved before a cue existed has fewer
    values[:, events] = cues[:, events]
    return values


# How the task cues enter the score (L2DConfig.cue_view). A person's style sets the level of many cues (a slow
# person's demos are long, a meandering one's paths roundabout) and is the same in all their demos, while
# faults come and go from demo to demo at a rate that is the person's skill. So the cues read against the
# same person's other demos (their style neighbours) tell skill from style where their level alone does not.
CUE_VIEWS = {
    "level": lambda cues, styles: cues,  # the cues as measured
    "spread": lambda cues, styles: np.c_[cues, cue_spread(cues, styles)],  # and their spread beside them
    "shortfall": cue_shortfall,  # against the person's better demos, instead of as measured
    "both": lambda cues, styles: np.c_[cues, cue_shortfall(cues, styles)],  # as measured and against their best
    "events": events_as_measured,  # event counts as measured, the rest against the person's better demos
}
_PREFIXES = {"level": "cue_", "spread": "spread_", "shortfall": "shortfall_", "both": "both_",
             "events": "events_"}  # saved-array names
# `cue_view="validated"`: of these views, the one whose weights rank a labelled level they were not fitted on
# best (cues.held_out_accuracy); the first where that cannot be measured (fewer than three levels labelled).
VALIDATED_VIEWS = ("shortfall", "level", "both")
# `cue_view="blend"`: these views' weighted scores, each standardised, averaged.
BLENDED_VIEWS = ("level", "shortfall")


def candidate_views(view: str) -> tuple[str, ...]:
    """Every view a score of `cue_view=view` may read, whatever the weights: "validated" picks one of
    VALIDATED_VIEWS, "blend" averages BLENDED_VIEWS."""
    return {"validated": VALIDATED_VIEWS, "blend": BLENDED_VIEWS}.get(view, (view,))


def chosen_view(view: str, weights: Mapping[str, CueWeights]) -> str:
    """The view `view` names: itself, or for "validated" the VALIDATED_VIEWS entry with the best held-out
    accuracy among those in `weights`."""
    if view != "validated":
        return view
    measured = {v: weights[v].held_out for v in VALIDATED_VIEWS if v in weights and np.isfinite(weights[v].held_out)}
    return max(measured, key=measured.__getitem__) if measured else VALIDATED_VIEWS[0]


@dataclass
class DemoCues:
    """What scoring reads of a set of demos besides their critic scores: each demo's task cues (cues.py) and
    style signature (style.py). Plain arrays, so a ranking can be scored again from them without the demos."""

    cues: np.ndarray  # (demos, len(CUES))
    styles: np.ndarray  # (demos, SIGNATURE_SIZE)

    @classmethod
    def of(cls, demos: Sequence[Demo], obs_keys: Sequence[str]) -> DemoCues:
        hand = position_key(obs_keys)
        cues = np.array([task_cues(d, hand) for d in demos]).reshape(len(demos), len(CUES))
        return cls(cues, signatures_of(demos, hand))


@dataclass
class LabelledEvidence:
    """What scoring needs from the labelled demos: their cues and styles and their labels, from which the labels'
    cue weights under each view of the cues (CUE_VIEWS) are fitted when a score first asks for them (`fits`, a
    cache). The chance check (a second a view at 150 labels) runs only where `cue_significance` asks for it, so a
    fit does not pay for it by default, and a saved model can be scored under any scoring fields.

    Models saved before the cues were kept hold the weights fitted then (`saved`: every view, checked) and no
    cues, so they score with those weights as they are; before the styles, with neither."""

    labelled: DemoCues | None
    labels: list[str]
    saved: dict[str, CueWeights] = field(default_factory=dict)
    fits: dict[tuple[str, bool, tuple[str, ...]], CueWeights] = field(default_factory=dict)

    @property
    def styles(self) -> np.ndarray | None:
        return None if self.labelled is None else self.labelled.styles

    @property
    def cue_count(self) -> int:
        """How many of CUES (from the first) the labelled cues or saved weights have: a model saved before a cue
        was added has not measured it."""
        if self.labelled is not None and len(self.labelled.cues):
            return self.labelled.cues.shape[1]
        return len(self.saved["level"].center) if "level" in self.saved else len(FIRST_CUES)

    def view_of(self, view: str, cues: np.ndarray, styles: np.ndarray, ignored: Sequence[str] = ()) -> np.ndarray:
        """Demos' cues as `view` reads them (CUE_VIEWS) and the weights weigh them: of the cues the labelled
        demos have, every column the `ignored` cues give left out (dropped, not zeroed: the weights' penalty
        is per cue, so a zeroed cue would still change the others' weights)."""
        count = self.cue_count
        form = CUE_VIEWS[view](np.asarray(cues[:, :count], dtype=float), styles)
        dropped = {CUES.index(name) for name in ignored}
        return form[:, [j for j in range(form.shape[1]) if j % count not in dropped]]

    def weights(self, view: str, checked: bool = False, ignored: Sequence[str] = ()) -> CueWeights | None:
        """The labels' weights of `view`'s cues, the `ignored` cues left out, with their chance check run if
        `checked`; None where a model saved before the cues were kept lacks that view."""
        if self.labelled is None or not len(self.labelled.cues):  # an old model: its weights as saved
            if any(CUES.index(name) < self.cue_count for name in ignored):
                raise ValueError(f"this model was saved before Discern kept the labelled demos' cues, so it cannot "
                                 f"leave out {', '.join(ignored)}: train it again")
            return self.saved.get(view)
        key = (view, checked, tuple(sorted(ignored)))
        found = self.fits.get(key) or (None if checked else self.fits.get((view, True, key[2])))
        if found is None:
            form = self.view_of(view, self.labelled.cues, self.labelled.styles, ignored)
            found = self.fits[key] = CueWeights.fit(form, self.labels, permutations=PERMUTATIONS if checked else 0)
        return found

    def views_for(self, view: str, checked: bool, ignored: Sequence[str] = ()) -> dict[str, CueWeights]:
        """The weights of every view a score of `cue_view=view` may read (candidate_views) that there are."""
        found = {v: self.weights(v, checked, ignored) for v in candidate_views(view)}
        return {v: w for v, w in found.items() if w is not None}

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {}
        for view, weights in self.saved.items():
            arrays.update({_PREFIXES[view] + k: v for k, v in weights.to_arrays().items()})
        if self.labelled is not None:
            arrays["labeled_cues"] = self.labelled.cues
            arrays["labeled_styles"] = self.labelled.styles
            arrays["labeled_ranks"] = np.array([RANK[label] for label in self.labels])
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> LabelledEvidence:
        weights = {view: CueWeights.from_arrays({k[len(prefix):]: v for k, v in arrays.items()
                                                 if k.startswith(prefix)})
                   for view, prefix in _PREFIXES.items() if prefix + "weights" in arrays}
        styles = arrays.get("labeled_styles")
        if styles is None:
            return cls(None, [], weights)
        styles = current_signatures(styles)  # saved with numbers signatures no longer hold
        cues = arrays.get("labeled_cues", np.zeros((0, len(CUES))))  # none: saved before they were kept
        labels = [LABELS[int(rank)] for rank in arrays["labeled_ranks"]]
        return cls(DemoCues(cues, styles), labels, weights)


def fit_evidence(labeled: Sequence[Demo], obs_keys: Sequence[str]) -> LabelledEvidence:
    """The labelled demos' cues, styles and labels; cue weights are fitted when first asked for."""
    return LabelledEvidence(DemoCues.of(labeled, obs_keys), known_labels(labeled))


def scoring_weights(config: L2DConfig, evidence: LabelledEvidence) -> list[tuple[str, CueWeights]]:
    """The cue weights a score under `config` averages: none without task cues, or where the labels support
    none beyond chance (`cue_significance`)."""
    if not config.task_cues:
        return []
    checked = config.cue_significance < 1.0
    candidates = evidence.views_for(config.cue_view, checked, config.ignored_cues)
    views = BLENDED_VIEWS if config.cue_view == "blend" else (chosen_view(config.cue_view, candidates),)
    return [(view, candidates[view]) for view in views
            if view in candidates and candidates[view].usable(config.cue_significance)]


def combine(config: L2DConfig, demos: Sequence[Demo], critic: np.ndarray,
            evidence: LabelledEvidence | None) -> np.ndarray:
    """Final scores of `demos` (ranked together) from their critic scores, as `config`'s scoring fields ask."""
    evidence = evidence or LabelledEvidence(None, [])
    if not scoring_weights(config, evidence) and config.propagation == 0:
        return np.asarray(critic, dtype=float)
    return combine_cues(config, DemoCues.of(demos, config.obs_keys), critic, evidence)


def combine_cues(config: L2DConfig, ranked: DemoCues, critic: np.ndarray,
                 evidence: LabelledEvidence | None) -> np.ndarray:
    """`combine` from the ranked demos' cues and styles instead of the demos."""
    critic = np.asarray(critic, dtype=float)
    evidence = evidence or LabelledEvidence(None, [])
    weighted = scoring_weights(config, evidence)
    if not weighted and config.propagation == 0:  # no weight, or none the labels support beyond chance
        return critic
    styles, labeled_styles = ranked.styles, evidence.styles
    combined = standardised(critic)
    familiar = 1.0  # how surely the ranked demos are labelled people's
    if config.critic_gate and labeled_styles is not None:
        familiar = critic_weight(novelty(styles, labeled_styles))
    if weighted:
        scores = [standardised(weights(evidence.view_of(view, ranked.cues, styles, config.ignored_cues)))
                  for view, weights in weighted]
        combined = familiar * combined + standardised(np.mean(scores, axis=0))
    if config.propagation > 0:
        anchors = ((labeled_styles, evidence.labels)
                   if config.anchor_labels and labeled_styles is not None and familiar > 0 else None)
        combined = propagate(combined, styles, beta=config.propagation, steps=config.propagation_steps,
                             neighbours=config.neighbours,
                             anchors=anchors, anchor_weight=familiar)
    return combined
