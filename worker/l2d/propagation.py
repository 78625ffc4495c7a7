"""Pool the evidence of one person's demos: each ranked demo's score drawn towards its style neighbours'.

In MH-style data a person's skill is the same across their demos, but a single demo often shows none of it: on
zoo worlds about one okay demo in five has no fault at all, so no per-demo score, however good, can put every
good demo first (ranking by the true fault count itself gets 79% of the top K right there). The unlabelled
demos are all there at ranking time, and demos whose style signatures (style.py) are close are most likely one
person's. So each ranked demo's score is drawn towards its neighbours' (Zhou et al. 2004, "Learning with local
and global consistency") over the k-nearest-neighbour graph of the demos ranked together: a person's demos
take on their shared evidence.

Optionally (`anchors`) the graph also holds the labelled demos, their values fixed at their labels, so a ranked
demo of a labelled person takes on that person's label. L2D weighs those edges by how surely the ranked demos
are labelled people's (evidence.py): when a new person moves like a labelled one (on the zoo, an okay person
with the labelled expert's style), the label would spread to the wrong person.

`beta` sets how far scores spread to the fixed point (0: not at all, the per-demo scores), or `steps` how many
rounds of neighbour means they take instead (L2D's default, `propagation_steps`); `neighbours` the graph's degree.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import sparse
from sklearn.neighbors import NearestNeighbors

from worker.l2d.data import Demo
from worker.l2d.style import SIGNATURE_SIZE, style_signature

LABEL_VALUES = {"good": 1.0, "okay": 0.0, "bad": -1.0}  # on the scale of the standardised per-demo scores
TOLERANCE = 1e-9  # of the fixed-point iteration, on standardised scores
MAX_ITERATIONS = 100_000  # beta <= 0.999 (the hyperparameter bound) needs about 21,000


def standardised(values: np.ndarray) -> np.ndarray:
    """Mean 0 and standard deviation 1 (or all 0 where the values do not vary)."""
    spread = values.std()
    return (values - values.mean()) / spread if spread > 0 else values - values.mean()


def standardised_columns(values: np.ndarray) -> np.ndarray:
    """Each column at mean 0 and standard deviation 1 (a constant column at 0): signatures made scale-free."""
    spread = values.std(axis=0)
    return (values - values.mean(axis=0)) / np.where(spread > 0, spread, 1.0)


def neighbour_graph(signatures: np.ndarray, neighbours: int) -> sparse.csr_matrix:
    """Row-normalised adjacency of the symmetric k-nearest-neighbour graph of standardised signatures (sparse:
    a dataset of 10,000 demos holds about 10 entries a row, not 10,000)."""
    count = len(signatures)
    z = standardised_columns(signatures)
    k = min(neighbours, count - 1)
    if k < 1:
        return sparse.csr_matrix((count, count))
    _, nearest = NearestNeighbors(n_neighbors=k + 1).fit(z).kneighbors(z)
    rows = np.repeat(np.arange(count), k + 1)
    adjacency = sparse.csr_matrix((np.ones(rows.size), (rows, nearest.ravel())), shape=(count, count))
    adjacency.setdiag(0)  # a point is its own nearest neighbour (or ties with a duplicate of itself)
    adjacency.eliminate_zeros()
    adjacency = adjacency.maximum(adjacency.T).tocsr()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return sparse.diags(np.divide(1.0, degree, out=np.zeros(count), where=degree > 0)) @ adjacency


def propagate(prior: np.ndarray, signatures: np.ndarray, *, beta: float, neighbours: int,
              anchors: tuple[np.ndarray, Sequence[str]] | None = None, anchor_weight: float = 1.0,
              steps: int = 0) -> np.ndarray:
    """Scores of the ranked demos after spreading: `prior` (their per-demo scores, standardised here) pulled
    towards their style neighbours' values; with `anchors` (the labelled demos' signatures and labels) those
    join the graph with their values fixed at LABEL_VALUES of their labels, each edge to one of them counting
    `anchor_weight` times an edge between ranked demos.

    With `steps` 0, solves f = (1 - beta) * prior + beta * W f on the ranked demos: the fixed point. With
    `steps` N, starts from the prior and N times gives each ranked demo the mean of its neighbours' values
    (`beta` then only says that scores spread at all). The fixed point at a beta near 1 follows the graph's
    connected parts more than its people: a few edges from one person to another carry as much as the share
    1 - beta of a demo's own score, so a person joined to a worse one by 3 % of their edges is pulled to them
    while a person with no edge out keeps their level (zoo Square world 10). A few steps average within a
    person, whose demos are close together, before much crosses the few edges to another.
    """
    prior = standardised(np.asarray(prior, dtype=float))
    if beta <= 0 or len(prior) < 2:
        return prior
    ranked = len(prior)
    held = np.zeros(ranked)  # each ranked demo's share of its neighbours' mean that labelled anchors give
    if anchors is None:
        among = neighbour_graph(signatures, neighbours)
    else:
        labeled_signatures, labels = anchors
        graph = neighbour_graph(np.concatenate([signatures, labeled_signatures]), neighbours)
        graph = graph[:ranked] @ sparse.diags(np.r_[np.ones(ranked), np.full(len(labels), anchor_weight)])
        degree = np.asarray(graph.sum(axis=1)).ravel()
        graph = sparse.diags(np.divide(1.0, degree, out=np.zeros(ranked), where=degree > 0)) @ graph
        label_values = np.array([LABEL_VALUES[label] for label in labels], dtype=float)
        among = graph[:ranked, :ranked]
        held = graph[:ranked, ranked:] @ label_values
    if steps > 0:
        values = prior
        for _ in range(steps):
            values = among @ values + held
        return values
    right = (1 - beta) * prior + beta * held
    # Fixed-point iteration: W is row-stochastic, so the error shrinks by beta each step, and each step costs
    # one sparse product (a direct solve fills in on a neighbour graph: minutes at 10,000 demos).
    values = right / (1 - beta)
    for _ in range(MAX_ITERATIONS):
        updated = right + beta * (among @ values)
        if np.max(np.abs(updated - values)) <= TOLERANCE:
            return updated
        values = updated
    return values


def signatures_of(demos: Sequence[Demo], hand_key: str) -> np.ndarray:
    """(len(demos), SIGNATURE_SIZE) style signatures, `hand_key` read as the hand's position."""
    return np.array([style_signature(d, hand_key) for d in demos]).reshape(len(demos), SIGNATURE_SIZE)
