"""The GMM over critic scores: one Gaussian per quality set (section 4, "Representing Suboptimality ...").

A demo's quality is read as a majority vote of its segments, each assigned to the most probable component.
Components are fitted on the critic scores of the known demos' segments and mapped to labels by their means:
the highest mean is `good`.
"""

from __future__ import annotations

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

    @classmethod
    def fit(cls, values_by_label: Mapping[str, np.ndarray], seed: int) -> QualityGMM:
        """Fit on each known label's values ((n,) or (n, d)); one component per label, initialised at its mean."""
        labels = sorted(values_by_label, key=RANK.__getitem__)
        data = [np.asarray(values_by_label[label], dtype=np.float64) for label in labels]
        data = [d[:, None] if d.ndim == 1 else d for d in data]
        means = np.stack([d.mean(axis=0) for d in data])
        mixture = GaussianMixture(n_components=len(labels), covariance_type="full", means_init=means,
                                  random_state=seed, reg_covar=1e-4, max_iter=500)
        mixture.fit(np.concatenate(data))
        return cls(mixture, map_components_by_mean(mixture.means_[:, 0], labels))

    def assign(self, values: np.ndarray) -> list[str]:
        """The label of the most probable component for each value."""
        values = np.asarray(values, dtype=np.float64)
        values = values[:, None] if values.ndim == 1 else values
        return [self.component_labels[c] for c in self.mixture.predict(values)]

    def probability(self, values: np.ndarray, label: str) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        values = values[:, None] if values.ndim == 1 else values
        columns = [i for i, name in enumerate(self.component_labels) if name == label]
        return self.mixture.predict_proba(values)[:, columns].sum(axis=1)

    def to_arrays(self) -> dict[str, np.ndarray]:
        m = self.mixture
        return {"weights": m.weights_, "means": m.means_, "covariances": m.covariances_,
                "precisions_cholesky": m.precisions_cholesky_, "component_labels": np.array(self.component_labels)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> QualityGMM:
        means = np.asarray(arrays["means"])
        mixture = GaussianMixture(n_components=len(means), covariance_type="full")
        mixture.weights_ = np.asarray(arrays["weights"])
        mixture.means_ = means
        mixture.covariances_ = np.asarray(arrays["covariances"])
        mixture.precisions_cholesky_ = np.asarray(arrays["precisions_cholesky"])
        return cls(mixture, [str(x) for x in arrays["component_labels"]])


def map_components_by_mean(component_means: Sequence[float], labels: Sequence[str]) -> list[str]:
    """Component i gets the label whose quality rank matches the rank of its mean (highest mean -> best)."""
    best_first = sorted(labels, key=RANK.__getitem__)
    order = np.argsort(-np.asarray(component_means, dtype=np.float64), kind="stable")
    mapping = [""] * len(order)
    for position, component in enumerate(order):
        mapping[component] = best_first[position]
    return mapping
