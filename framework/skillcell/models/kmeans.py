"""k-means with greedy k-means++ seeding (Arthur and Vassilvitskii 2007; scikit-learn's variant).

Greedy seeding draws ``2 + log k`` candidates for each new centre, each with probability
proportional to its squared distance to the nearest centre so far, and keeps the candidate that
lowers the inertia (the sum of those squared distances) most; Lloyd iterations follow. The plain
(one-candidate) seeding of :func:`scipy.cluster.vq.kmeans2` more often leaves two centres in one
cluster and none in another, an optimum EM does not leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KMeansResult:
    """centres : ``(k, D)``; labels : ``(N,)`` nearest centre of each sample; inertia : sum of
    squared distances to it (units of the data, squared)."""

    centres: np.ndarray
    labels: np.ndarray
    inertia: float


def squared_distances(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``(N, k)`` squared Euclidean distances of samples ``x`` (N, D) to ``centres`` (k, D)."""
    return np.sum((x[:, None, :] - centres[None]) ** 2, axis=-1)


def greedy_kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator,
                     n_local_trials: int | None = None) -> np.ndarray:
    """``(k, D)`` initial centres chosen among the samples ``x`` (N, D) by greedy k-means++."""
    n = len(x)
    trials = 2 + int(np.log(k)) if n_local_trials is None else n_local_trials
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    closest = squared_distances(x, centres[:1])[:, 0]
    for c in range(1, k):
        total = closest.sum()
        if total <= 0:   # every sample sits on a centre: any sample will do
            candidates = rng.integers(n, size=trials)
        else:
            cumulative = np.cumsum(closest)
            draws = rng.uniform(size=trials) * total
            candidates = np.searchsorted(cumulative, draws, side="right")
            candidates = np.minimum(candidates, n - 1)
        new = np.minimum(closest[None], squared_distances(x, x[candidates]).T)   # (trials, N)
        best = int(np.argmin(new.sum(axis=1)))
        centres[c], closest = x[candidates[best]], new[best]
    return centres


def lloyd(x: np.ndarray, centres: np.ndarray, max_iter: int = 300) -> KMeansResult:
    """Lloyd iterations from ``centres`` (k, D) until the labels stop changing. A centre left
    without samples is moved to the sample farthest from its own centre."""
    centres = np.array(centres, dtype=float)
    labels = None
    for _ in range(max_iter):
        dist = squared_distances(x, centres)
        new = dist.argmin(axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=len(centres))
        for empty in np.flatnonzero(counts == 0):
            far = int(np.argmax(dist[np.arange(len(x)), labels]))
            labels[far] = empty
            dist[far] = 0.0
        counts = np.bincount(labels, minlength=len(centres))
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, x)
        centres = sums / counts[:, None]
    dist = squared_distances(x, centres)
    labels = dist.argmin(axis=1)
    return KMeansResult(centres, labels, float(dist[np.arange(len(x)), labels].sum()))


def kmeans(x: np.ndarray, k: int, rng: np.random.Generator) -> KMeansResult:
    """k-means of ``x`` (N, D) into ``k`` clusters: greedy k-means++ seeding, then Lloyd."""
    x = np.asarray(x, dtype=float)
    if not 1 <= k <= len(x):
        raise ValueError(f"need 1 <= k <= N={len(x)}, got {k}")
    return lloyd(x, greedy_kmeans_pp(x, k, rng))
