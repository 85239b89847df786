"""Tests for skillcell.models.kmeans and the k-means++ initialisation of TP-GMM EM."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.models.frames import Layout
from skillcell.models.kmeans import greedy_kmeans_pp, kmeans, lloyd
from skillcell.models.synthetic import separated_mixture
from skillcell.models.tpgmm import fit_tpgmm

CORNERS = np.array([[0, 0], [100, 0], [0, 100], [100, 100], [50, 200]], dtype=float)
SIZES = [200, 100, 50, 20, 10]


def clusters() -> tuple[np.ndarray, np.ndarray]:
    """Five unit clusters 100 apart, of very different sizes, and their labels."""
    rng = np.random.default_rng(0)
    x = np.concatenate([c + rng.normal(size=(n, 2)) for c, n in zip(CORNERS, SIZES, strict=True)])
    return x, np.repeat(np.arange(len(SIZES)), SIZES)


def clusters_hit(centres: np.ndarray) -> int:
    return len(set(np.argmin(((centres[:, None] - CORNERS[None]) ** 2).sum(-1), axis=1)))


def test_greedy_seeding_puts_a_centre_in_every_separated_cluster():
    """The small clusters weigh little in one draw; the greedy choice among 2 + log k draws finds
    them on every seed, one draw per centre (plain k-means++) does not."""
    x, _ = clusters()
    greedy = [clusters_hit(greedy_kmeans_pp(x, 5, np.random.default_rng(s))) for s in range(30)]
    plain = [clusters_hit(greedy_kmeans_pp(x, 5, np.random.default_rng(s), n_local_trials=1))
             for s in range(30)]
    assert greedy == [5] * 30
    assert min(plain) < 5


def test_kmeans_recovers_the_clusters_and_lloyd_is_at_a_fixed_point():
    x, labels = clusters()
    result = kmeans(x, 5, np.random.default_rng(3))
    mapping = {int(a): int(b) for a, b in zip(labels, result.labels, strict=True)}
    assert len(set(mapping.values())) == 5
    assert np.array_equal(result.labels, [mapping[int(a)] for a in labels])
    again = lloyd(x, result.centres)
    assert np.array_equal(again.labels, result.labels)
    np.testing.assert_allclose(again.centres, result.centres)
    brute = sum(np.sum((x[result.labels == j] - x[result.labels == j].mean(0)) ** 2)
                for j in range(5))
    assert result.inertia == pytest.approx(brute)


def test_lloyd_refills_a_centre_left_without_samples():
    x, _ = clusters()
    result = lloyd(x, np.array([[0, 0], [1, 1], [100, 0], [0, 100], [1e4, 1e4]], float))
    assert len(np.unique(result.labels)) == 5


def test_kmeans_pp_init_reaches_better_optima_than_the_plain_init_on_separated_data():
    """On the 16 fixed problems (8 separated clusters, 2 frames), EM from greedy k-means++ ends
    more likely than from scipy's plain seeding in 12 and less in one; 0.3 nats per sample on
    average (tools/compare_models.py prints the table)."""
    gains = []
    for seed in range(16):
        problem = separated_mixture(seed)
        old, new = (fit_tpgmm(problem.Z, 8, problem.model.layout, init=init, seed=seed)
                    .trace.log_likelihood[-1] / len(problem.Z) for init in ("kmeans", "kmeans++"))
        gains.append(new - old)
    gains = np.array(gains)
    assert np.sum(gains > 0.01) >= 12 and np.sum(gains < -0.01) <= 1
    assert gains.mean() > 0.3


def test_restarts_keep_the_best_run_and_the_first_run_is_the_single_fit():
    problem = separated_mixture(14)
    layout = problem.model.layout
    single = fit_tpgmm(problem.Z, 8, layout, init="kmeans++", seed=14)
    best = fit_tpgmm(problem.Z, 8, layout, init="kmeans++", n_init=5, seed=14)
    assert best.trace.objective[-1] >= single.trace.objective[-1]
    assert best.trace.objective[-1] > single.trace.objective[-1] + 0.1 * len(problem.Z)
    first = fit_tpgmm(problem.Z, 8, layout, init="kmeans++", n_init=1, seed=14)
    np.testing.assert_array_equal(first.model.means, single.model.means)


def test_kmeans_pp_init_refuses_more_components_than_distinct_states():
    Z = np.repeat(np.array([[[0.0, 0.0]], [[5.0, 5.0]]]), 10, axis=0)
    with pytest.raises(ValueError, match="fewer than 3 clusters"):
        fit_tpgmm(Z, 3, Layout.euclidean(2), init="kmeans++")
    with pytest.raises(ValueError, match="n_init"):
        fit_tpgmm(Z, 2, Layout.euclidean(2), n_init=2)
