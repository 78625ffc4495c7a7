"""The GMM over critic scores: one Gaussian per quality set (section 4, "Representing Suboptimality ...").

A demo's quality is read as a majority vote of its segments, each assigned to a component. Components are
fitted on the critic scores of the known demos' segments and mapped to labels by their means: the highest mean
is `good`.

The paper assigns each segment to its most probable component. On one dimension that is not monotone in the
score: a component wider than its neighbour wins again far beyond the neighbour's mean, so a segment that the
critic rates above every good one can be called okay. Demos from people the model has not seen sit exactly
there, off the known demos' scores: on generated Square, unseen split, seed 0, the most probable component ranked
good demos below random (ROC-AUC 0.20) while their mean critic scores ranked them well (0.93). `monotone`
assignment (the default) keeps the GMM's boundary between each pair of neighbouring components, found between
their means, and labels every score above a boundary at least as well as the component above it.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.mixture import GaussianMixture

from worker.l2d.data import RANK


@dataclass
class QualityGMM:
    """A fitted 1-d (or, for the rank variant, 2-d) mixture and the label of each component."""

    mixture: GaussianMixture
    component_labels: list[str]  # component index -> label
    monotone: bool = False  # 1-d only: labels by the boundaries between neighbouring components (see above)

    @classmethod
    def fit(cls, values_by_label: Mapping[str, np.ndarray], seed: int, *, monotone: bool = False) -> QualityGMM:
        """Fit on each known label's values ((n,) or (n, d)); one component per label, initialised at its mean."""
        labels = sorted(values_by_label, key=RANK.__getitem__)
        data = [np.asarray(values_by_label[label], dtype=np.float64) for label in labels]
        data = [d[:, None] if d.ndim == 1 else d for d in data]
        means = np.stack([d.mean(axis=0) for d in data])
        mixture = GaussianMixture(n_components=len(labels), covariance_type="full", means_init=means,
                                  random_state=seed, reg_covar=1e-4, max_iter=500)
        mixture.fit(np.concatenate(data))
        return cls(mixture, map_components_by_mean(mixture.means_[:, 0], labels), monotone and data[0].shape[1] == 1)

    def assign(self, values: np.ndarray) -> list[str]:
        """The label of each value's component: the most probable one, or (monotone) the one whose band between
        boundaries the value falls in."""
        values = np.asarray(values, dtype=np.float64)
        if self.monotone:
            order, edges = self.boundaries()
            return [self.component_labels[order[i]] for i in np.searchsorted(edges, values.ravel(), side="right")]
        values = values[:, None] if values.ndim == 1 else values
        return [self.component_labels[c] for c in self.mixture.predict(values)]

    def boundaries(self) -> tuple[np.ndarray, np.ndarray]:
        """1-d: the components from lowest mean to highest, and the score at which each next one takes over.

        Between two neighbouring means, the boundary is where the higher component's weighted density overtakes
        the lower one's (bisection); at a mean when one dominates the whole interval. Boundaries never decrease.
        """
        m = self.mixture
        means = m.means_[:, 0]
        order = np.argsort(means, kind="stable")
        sd = np.sqrt(m.covariances_.reshape(len(means), -1)[:, 0])

        def advantage(x: float, lo: int, hi: int) -> float:  # log weighted density of hi minus that of lo
            def log_density(c: int) -> float:
                return float(np.log(m.weights_[c]) - np.log(sd[c]) - 0.5 * ((x - means[c]) / sd[c]) ** 2)
            return log_density(hi) - log_density(lo)

        edges: list[float] = []
        for lo, hi in itertools.pairwise(order):
            a, b = float(means[lo]), float(means[hi])
            if advantage(a, lo, hi) >= 0:
                edge = a
            elif advantage(b, lo, hi) <= 0:
                edge = b
            else:
                for _ in range(60):
                    mid = 0.5 * (a + b)
                    a, b = (mid, b) if advantage(mid, lo, hi) < 0 else (a, mid)
                edge = 0.5 * (a + b)
            edges.append(max(edge, edges[-1]) if edges else edge)
        return order, np.asarray(edges)

    def probability(self, values: np.ndarray, label: str) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        values = values[:, None] if values.ndim == 1 else values
        columns = [i for i, name in enumerate(self.component_labels) if name == label]
        return self.mixture.predict_proba(values)[:, columns].sum(axis=1)

    def to_arrays(self) -> dict[str, np.ndarray]:
        m = self.mixture
        return {"weights": m.weights_, "means": m.means_, "covariances": m.covariances_,
                "precisions_cholesky": m.precisions_cholesky_, "component_labels": np.array(self.component_labels),
                "monotone": np.array(self.monotone)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> QualityGMM:
        means = np.asarray(arrays["means"])
        mixture = GaussianMixture(n_components=len(means), covariance_type="full")
        mixture.weights_ = np.asarray(arrays["weights"])
        mixture.means_ = means
        mixture.covariances_ = np.asarray(arrays["covariances"])
        mixture.precisions_cholesky_ = np.asarray(arrays["precisions_cholesky"])
        # models saved before monotone assignment existed used the most probable component
        monotone = bool(arrays["monotone"]) if "monotone" in arrays else False
        return cls(mixture, [str(x) for x in arrays["component_labels"]], monotone)


def map_components_by_mean(component_means: Sequence[float], labels: Sequence[str]) -> list[str]:
    """Component i gets the label whose quality rank matches the rank of its mean (highest mean -> best)."""
    best_first = sorted(labels, key=RANK.__getitem__)
    order = np.argsort(-np.asarray(component_means, dtype=np.float64), kind="stable")
    mapping = [""] * len(order)
    for position, component in enumerate(order):
        mapping[component] = best_first[position]
    return mapping
