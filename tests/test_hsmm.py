"""Tests of :mod:`skillcell.models.hsmm`: semi-Markov chains, their forward variables and
explicit-duration Viterbi (against brute-force enumeration of segmentations), the counts-based
fit from labels, and TP-HSMM learning from simulated demonstrations of a known HSMM.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp

from skillcell.models import synthetic
from skillcell.models.frames import Frame, Layout
from skillcell.models.hsmm import (
    TPHSMM,
    Segment,
    SemiMarkovChain,
    fit_semi_markov,
    fit_tphsmm,
    fit_tphsmm_choosing,
)
from skillcell.models.lqt import lqt_recursive, stepwise_targets
from skillcell.models.tpgmm import fit_tpgmm

SETTINGS = settings(max_examples=25, deadline=None)


def _log(x) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(x, dtype=float))


# --- tiny random chains and brute force -----------------------------------------------------------

def random_chain(rng: np.random.Generator, k: int, dmax: int, *, acyclic: bool = False,
                 no_exit: bool = False) -> SemiMarkovChain:
    """A random chain of ``k`` components. ``acyclic``: transitions only to higher indices (the last
    component always exits). ``no_exit``: the skill never ends (needs a cycle)."""
    trans = np.zeros((k, k))
    exit_ = np.zeros(k)
    for h in range(k):
        targets = [j for j in range(k) if j != h and (j > h or not acyclic)]
        p = rng.dirichlet(np.ones(len(targets) + (0 if no_exit else 1)))
        trans[h, targets] = p[:len(targets)]
        if not no_exit:
            exit_[h] = p[-1]
    return SemiMarkovChain(_log(rng.dirichlet(np.ones(k))), _log(trans), _log(exit_),
                           rng.uniform(1.0, dmax, k), rng.uniform(0.5, 2.0, k), dmax)


def duration_tables(chain: SemiMarkovChain) -> tuple[np.ndarray, np.ndarray]:
    """Log pmf and log survival ``(K, dmax)`` of the discretised Gaussian durations, computed here
    independently of the chain's own tables: ``P(d) ~ exp(-z^2 / 2)``, ``S(d) = sum_{d' >= d} P(d')``."""
    d = np.arange(1, chain.max_duration + 1)
    z = (d[None] - chain.duration_mean[:, None]) / chain.duration_std[:, None]
    log_pmf = -0.5 * z ** 2
    log_pmf -= logsumexp(log_pmf, axis=1, keepdims=True)
    log_surv = np.stack([logsumexp(log_pmf[:, i:], axis=1) for i in range(len(d))], axis=1)
    return log_pmf, log_surv


def segmentations(length: int, k: int, dmax: int):
    """Every stay sequence ``[(component, duration), ...]`` with durations in ``1..dmax`` summing to
    ``length`` and no two consecutive stays in the same component."""
    def rec(remaining, prev):
        for d in range(1, min(dmax, remaining) + 1):
            for c in range(k):
                if c == prev:
                    continue
                if d == remaining:
                    yield [(c, d)]
                else:
                    for rest in rec(remaining - d, c):
                        yield [(c, d)] + rest
    yield from rec(length, -1)


def path_log_weight(chain: SemiMarkovChain, path, *, b: np.ndarray | None = None,
                    start: np.ndarray | None = None, censor_last: bool = False,
                    tables: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Log-probability of a stay sequence: start (initial by default), transitions, durations
    (the last one censored with the survival function if asked) and per-step observations ``b``.
    ``tables``: the chain's :func:`duration_tables`, if already at hand."""
    log_pmf, log_surv = duration_tables(chain) if tables is None else tables
    start = chain.log_initial if start is None else start
    lp, t = 0.0, 0
    for i, (c, d) in enumerate(path):
        lp += start[c] if i == 0 else chain.log_transition[path[i - 1][0], c]
        lp += log_surv[c, d - 1] if censor_last and i == len(path) - 1 else log_pmf[c, d - 1]
        if b is not None:
            lp += b[t:t + d, c].sum()
        t += d
    return lp


def as_pairs(segments: list[Segment]) -> list[tuple[int, int]]:
    return [(s.component, s.duration) for s in segments]


# --- SemiMarkovChain: construction and duration tables ---------------------------------------------

def _valid_parts(k=3):
    trans = np.array([[0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]])[:k, :k]
    exit_ = 1.0 - trans.sum(axis=1)
    return dict(log_initial=_log(np.eye(k)[0]), log_transition=_log(trans), log_exit=_log(exit_),
                duration_mean=np.full(k, 3.0), duration_std=np.ones(k), max_duration=6)


def test_valid_chain_constructs():
    assert SemiMarkovChain(**_valid_parts()).n_components == 3


@pytest.mark.parametrize("change", [
    {"log_transition": np.zeros((3, 3))},                       # finite self-transitions
    {"log_transition": _log(np.array([[0.5, 0.5, 0], [0, 0, 1], [0, 0, 0]]))},  # one self-loop
    {"log_transition": np.full((3, 2), -np.inf)},               # not square
    {"log_transition": np.full((2, 2), -np.inf)},               # wrong K
    {"log_exit": np.zeros(2)},
    {"log_exit": np.zeros((3, 1))},
    {"duration_std": np.array([1.0, 0.0, 1.0])},
    {"duration_std": np.array([1.0, -1.0, 1.0])},
    {"max_duration": 0},
])
def test_chain_rejects_invalid_parameters(change):
    with pytest.raises(ValueError):
        SemiMarkovChain(**{**_valid_parts(), **change})


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(1, 4), dmax=st.integers(1, 12))
@SETTINGS
def test_duration_tables_are_a_truncated_discretised_gaussian(seed, k, dmax):
    rng = np.random.default_rng(seed)
    chain = SemiMarkovChain(np.full(k, -np.log(k)), np.full((k, k), -np.inf), np.zeros(k),
                            rng.uniform(-2, 15, k), rng.uniform(0.3, 5, k), dmax)
    log_pmf, log_surv = duration_tables(chain)
    assert chain.log_duration_pmf.shape == chain.log_duration_survival.shape == (k, dmax)
    np.testing.assert_allclose(chain.log_duration_pmf, log_pmf, atol=1e-9)
    np.testing.assert_allclose(chain.log_duration_survival, log_surv, atol=1e-9)
    np.testing.assert_allclose(chain.log_duration_survival[:, 0], 0.0, atol=1e-12)  # stay >= 1
    assert np.all(chain.log_duration_survival <= 0.0)


def test_duration_tables_do_not_underflow_far_from_the_mean():
    # A Gaussian 200 standard deviations away from 1..dmax underflows in the linear domain.
    chain = SemiMarkovChain(np.zeros(1), np.full((1, 1), -np.inf), np.zeros(1),
                            np.array([300.0]), np.array([1.0]), 5)
    pmf = chain.log_duration_pmf[0]
    assert np.all(np.isfinite(pmf)) and np.all(np.isfinite(chain.log_duration_survival))
    np.testing.assert_allclose(logsumexp(pmf), 0.0, atol=1e-12)
    assert np.all(np.diff(pmf) > 0)  # the longest stay is the most likely, not a 0/0


# --- forward variables ----------------------------------------------------------------------------

def brute_force_forward(chain: SemiMarkovChain, horizon: int, b: np.ndarray):
    """``log_end`` and ``log_occupancy`` ``(T, K)`` summed over all segmentations."""
    k, tables = chain.n_components, duration_tables(chain)
    log_end = np.full((horizon, k), -np.inf)
    log_occ = np.full((horizon, k), -np.inf)
    for t in range(horizon):
        ends = [[] for _ in range(k)]
        occs = [[] for _ in range(k)]
        for path in segmentations(t + 1, k, chain.max_duration):
            last = path[-1][0]
            # a stay that ends exactly at t: its whole duration is drawn from the pmf ...
            ends[last].append(path_log_weight(chain, path, b=b, tables=tables))
            # ... a stay that covers t (started at t - d + 1, lasts at least d): the survival.
            occs[last].append(path_log_weight(chain, path, b=b, censor_last=True, tables=tables))
        for c in range(k):
            log_end[t, c] = logsumexp(ends[c]) if ends[c] else -np.inf
            log_occ[t, c] = logsumexp(occs[c]) if occs[c] else -np.inf
    return log_end, log_occ


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 3), dmax=st.integers(2, 4),
       horizon=st.integers(5, 6), n_obs=st.integers(0, 6), observed=st.booleans(),
       acyclic=st.booleans())
@SETTINGS
def test_forward_matches_brute_force_enumeration(seed, k, dmax, horizon, n_obs, observed, acyclic):
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax, acyclic=acyclic)
    n_obs = min(n_obs, horizon)
    log_obs = 2.0 * rng.standard_normal((n_obs, k)) if observed else None
    b = np.zeros((horizon, k))
    if observed:
        b[:n_obs] = log_obs
    log_end, log_occ = chain.forward(horizon, log_obs)
    bf_end, bf_occ = brute_force_forward(chain, horizon, b)
    assert log_end.shape == log_occ.shape == (horizon, k)
    np.testing.assert_allclose(logsumexp(log_end, axis=1), logsumexp(bf_end, axis=1), atol=1e-9)
    np.testing.assert_allclose(logsumexp(log_occ, axis=1), logsumexp(bf_occ, axis=1), atol=1e-9)
    np.testing.assert_allclose(log_end, bf_end, atol=1e-9)
    np.testing.assert_allclose(log_occ, bf_occ, atol=1e-9)


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(1, 4), dmax=st.integers(1, 8),
       acyclic=st.booleans())
@SETTINGS
def test_unobserved_occupancy_is_the_probability_that_the_skill_still_runs(seed, k, dmax, acyclic):
    # Without observations, sum_k P(in k at t) = 1 - P(the skill ended before t), and a skill ends
    # at t' when a stay ends at t' and leaves by the exit.
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax, acyclic=acyclic)
    horizon = 25
    log_end, log_occ = chain.forward(horizon)
    ended_at = np.exp(logsumexp(log_end + chain.log_exit, axis=1))
    running = 1.0 - np.concatenate([[0.0], np.cumsum(ended_at)[:-1]])
    np.testing.assert_allclose(np.exp(logsumexp(log_occ, axis=1)), running, atol=1e-9)
    assert np.exp(logsumexp(log_occ[0])) == pytest.approx(1.0, abs=1e-12)


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 4), dmax=st.integers(1, 8))
@SETTINGS
def test_unobserved_occupancy_is_a_distribution_when_the_skill_cannot_end(seed, k, dmax):
    chain = random_chain(np.random.default_rng(seed), k, dmax, no_exit=True)
    _, log_occ = chain.forward(40)
    np.testing.assert_allclose(np.exp(logsumexp(log_occ, axis=1)), 1.0, atol=1e-9)


def test_forward_without_observations_equals_forward_with_zero_log_likelihoods():
    chain = random_chain(np.random.default_rng(3), 3, 5)
    unobserved = chain.forward(12)
    zero = chain.forward(12, np.zeros((12, 3)))
    np.testing.assert_allclose(unobserved[0], zero[0], atol=1e-12)
    np.testing.assert_allclose(unobserved[1], zero[1], atol=1e-12)


def test_forward_stays_finite_where_linear_probabilities_underflow():
    # log-likelihoods of -800 per step make every joint probability 0.0 in float64; the filtered
    # activations are invariant to a per-step constant and must come out unchanged.
    rng = np.random.default_rng(7)
    chain = random_chain(rng, 3, 6, no_exit=True)
    log_obs = rng.standard_normal((30, 3))
    _, occ = chain.forward(30, log_obs)
    end_tiny, occ_tiny = chain.forward(30, log_obs - 800.0)
    assert np.all(np.isfinite(logsumexp(occ_tiny, axis=1)))
    assert np.isfinite(logsumexp(end_tiny[-1]))
    np.testing.assert_allclose(occ_tiny - logsumexp(occ_tiny, axis=1, keepdims=True),
                               occ - logsumexp(occ, axis=1, keepdims=True), atol=1e-8)


def test_forward_filters_towards_the_observed_component():
    # A left-right chain; observations say "component 1" from step 3 on: filtered activation follows.
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0, 0]), np.log([[0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]]),
                                np.log([0, 0, 1.0]), np.array([4.0, 4, 4]), np.ones(3), 8)
    log_obs = np.full((8, 3), -10.0)
    log_obs[:3, 0] = 0.0
    log_obs[3:, 1] = 0.0
    _, occ = chain.forward(10, log_obs)
    act = np.exp(occ - logsumexp(occ, axis=1, keepdims=True))
    assert np.all(act[:3, 0] > 0.99)
    assert np.all(act[3:8, 1] > 0.99)


@pytest.mark.parametrize("shape", [(3, 2), (3, 4), (7, 3)])
def test_forward_rejects_observations_of_the_wrong_shape(shape):
    chain = random_chain(np.random.default_rng(0), 3, 4)
    with pytest.raises(ValueError):
        chain.forward(6, np.zeros(shape))


# --- explicit-duration Viterbi ---------------------------------------------------------------------

def brute_force_best_until_exit(chain: SemiMarkovChain, start: np.ndarray) -> float:
    """Best log-score of a stay sequence that ends with the exit.

    Only sequences visiting each component at most once are enumerated: removing a cycle
    ``c -> ... -> c`` from a sequence drops factors that are all <= 1, so the best sequence has none.
    """
    k, dmax, tables = chain.n_components, chain.max_duration, duration_tables(chain)
    best = -np.inf
    for n in range(1, k + 1):
        for comps in itertools.permutations(range(k), n):
            for durs in itertools.product(range(1, dmax + 1), repeat=n):
                path = list(zip(comps, durs, strict=False))
                best = max(best, path_log_weight(chain, path, start=start, tables=tables)
                           + chain.log_exit[comps[-1]])
    return best


def brute_force_best_in_horizon(chain: SemiMarkovChain, start: np.ndarray, horizon: int):
    """All ways to fill the horizon, best first, as (score, stays as returned).

    Either the horizon cuts the last stay short (its duration censored), or the skill ends
    (exit) after L <= horizon steps and its last component is held for the rest.
    """
    tables = duration_tables(chain)
    k, dmax = chain.n_components, chain.max_duration
    scored = [(path_log_weight(chain, p, start=start, censor_last=True, tables=tables), p)
              for p in segmentations(horizon, k, dmax)]
    for length in range(1, horizon + 1):
        for p in segmentations(length, k, dmax):
            score = path_log_weight(chain, p, start=start, tables=tables) + chain.log_exit[p[-1][0]]
            held = p[:-1] + [(p[-1][0], p[-1][1] + horizon - length)]
            scored.append((score, held))
    return sorted(scored, key=lambda sp: sp[0], reverse=True)


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 3), dmax=st.integers(1, 4),
       acyclic=st.booleans(), with_obs=st.booleans(), with_prior=st.booleans())
@SETTINGS
def test_viterbi_until_exit_matches_brute_force(seed, k, dmax, acyclic, with_obs, with_prior):
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax, acyclic=acyclic)
    log_obs = 3.0 * rng.standard_normal(k) if with_obs else None
    log_prior = _log(rng.dirichlet(np.ones(k))) if with_prior else None
    start = (chain.log_initial if log_prior is None else log_prior) + (0 if log_obs is None else log_obs)
    segments = chain.most_likely_segments(log_obs, log_prior=log_prior)
    pairs = as_pairs(segments)
    assert all(isinstance(s, Segment) for s in segments)
    assert all(a[0] != b[0] for a, b in zip(pairs, pairs[1:], strict=False))
    assert all(1 <= d <= dmax for _, d in pairs)
    score = path_log_weight(chain, pairs, start=start) + chain.log_exit[pairs[-1][0]]
    assert score == pytest.approx(brute_force_best_until_exit(chain, start), abs=1e-9)


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 3), dmax=st.integers(2, 4),
       horizon=st.integers(1, 7), with_obs=st.booleans())
@SETTINGS
def test_viterbi_in_horizon_matches_brute_force(seed, k, dmax, horizon, with_obs):
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax)  # cyclic: every horizon can be filled
    log_obs = 3.0 * rng.standard_normal(k) if with_obs else None
    start = chain.log_initial + (0 if log_obs is None else log_obs)
    pairs = as_pairs(chain.most_likely_segments(log_obs, horizon=horizon))
    assert sum(d for _, d in pairs) == horizon
    assert all(a[0] != b[0] for a, b in zip(pairs, pairs[1:], strict=False))
    ranked = brute_force_best_in_horizon(chain, start, horizon)
    scores = [sc for sc, p in ranked if p == pairs]        # its best reading (cut, or ended and held)
    assert scores and scores[0] == pytest.approx(ranked[0][0], abs=1e-9)
    if len(ranked) == 1 or ranked[0][0] - ranked[1][0] > 1e-6:  # unique optimum: same sequence
        assert pairs == ranked[0][1]


@pytest.mark.parametrize("horizon", [None, 6, 20])
@pytest.mark.parametrize("j", [0, 1, 2])
def test_a_strong_current_observation_decides_the_first_stay(j, horizon):
    rng = np.random.default_rng(11)
    chain = random_chain(rng, 3, 6)
    prior = _log([0.90, 0.05, 0.05])  # the prior disagrees with the observation unless j == 0
    log_obs = np.full(3, -40.0)
    log_obs[j] = 0.0
    segments = chain.most_likely_segments(log_obs, log_prior=prior, horizon=horizon)
    assert segments[0].component == j
    if horizon is not None:
        assert sum(s.duration for s in segments) == horizon


def test_viterbi_prefers_the_prior_without_an_observation():
    chain = random_chain(np.random.default_rng(11), 3, 6)
    for j in range(3):
        prior = np.full(3, -30.0)
        prior[j] = 0.0
        assert chain.most_likely_segments(log_prior=prior)[0].component == j


def test_viterbi_left_right_chain_gives_the_modal_durations():
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0, 0]), np.log([[0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]]),
                                np.log([0, 0, 1.0]), np.array([4.2, 7.0, 2.8]), np.ones(3), 12)
    assert as_pairs(chain.most_likely_segments()) == [(0, 4), (1, 7), (2, 3)]
    # in a horizon shorter than the skill, the last stay is cut short
    assert as_pairs(chain.most_likely_segments(horizon=8)) == [(0, 4), (1, 4)]


def test_viterbi_rejects_a_horizon_below_one():
    chain = random_chain(np.random.default_rng(0), 2, 3)
    with pytest.raises(ValueError):
        chain.most_likely_segments(horizon=0)


def test_viterbi_raises_when_no_sequence_reaches_an_exit():
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0]), np.log([[0, 1.0], [1.0, 0]]), np.log([0, 0.0]),
                                np.array([2.0, 2.0]), np.ones(2), 3)
    with pytest.raises(ValueError):
        chain.most_likely_segments()


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 3), dmax=st.integers(1, 4),
       steps=st.integers(1, 6))
@SETTINGS
def test_current_stay_matches_brute_force(seed, k, dmax, steps):
    """Over every way the observed steps can have been spent: where the skill is now, and how
    long its current stay still lasts, P(D = e - 1 + r | D >= e) averaged over the elapsed e.
    A current stay longer than max_duration (a stall) weighs P(D >= max_duration) and ends now."""
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax)
    b = 2.0 * rng.standard_normal((steps, k))
    tables = duration_tables(chain)
    log_pmf, log_surv = tables
    weight = np.full(k, -np.inf)
    remaining = np.full((k, dmax), -np.inf)
    for done in range(steps):                               # steps in complete earlier stays
        for prefix in (segmentations(done, k, dmax) if done else [[]]):
            w_prefix = path_log_weight(chain, prefix, b=b, tables=tables) if prefix else 0.0
            e = steps - done
            for j in range(k):
                if prefix and prefix[-1][0] == j:
                    continue
                enter = chain.log_transition[prefix[-1][0], j] if prefix else chain.log_initial[j]
                w = w_prefix + enter + log_surv[j, min(e, dmax) - 1] + b[done:, j].sum()
                weight[j] = np.logaddexp(weight[j], w)
                for r in range(1, dmax + 1):
                    if e > dmax:
                        p = 0.0 if r == 1 else -np.inf
                    elif e - 1 + r <= dmax:
                        p = log_pmf[j, e + r - 2] - log_surv[j, e - 1]
                    else:
                        continue
                    remaining[j, r - 1] = np.logaddexp(remaining[j, r - 1], w + p)
    log_prior, log_rem = chain.current_stay(b)
    np.testing.assert_allclose(np.exp(log_prior), np.exp(weight - logsumexp(weight)), atol=1e-10)
    seen = np.isfinite(weight)
    np.testing.assert_allclose(np.exp(log_rem[seen]), np.exp(remaining[seen] - weight[seen, None]),
                               atol=1e-10)
    np.testing.assert_allclose(np.exp(log_rem).sum(axis=1), 1.0, atol=1e-10)


def test_a_stalled_stay_is_still_recognised_and_expected_to_end_now():
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0, 0]), np.log([[0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]]),
                                np.log([0, 0, 1.0]), np.array([4.0, 4, 4]), np.ones(3), 8)
    log_obs = np.full((19, 3), -10.0)
    log_obs[:4, 0] = 0.0
    log_obs[4:, 1] = 0.0                       # 15 steps in component 1: far past max_duration 8
    log_prior, log_rem = chain.current_stay(log_obs)
    assert np.exp(log_prior[1]) > 0.99
    assert np.exp(log_rem[1, 0]) > 0.99          # overdue: it ends now
    log_obs[10] = -np.inf                        # a step no component can explain
    with pytest.raises(ValueError, match="19 observed steps"):
        chain.current_stay(log_obs)


def test_a_horizon_longer_than_the_skill_holds_its_last_component():
    # Left-right 0 -> 1 -> exit with stays of at most 3 steps: the skill is over within 6 steps.
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0]), np.log([[0, 1.0], [0, 0]]), np.log([0, 1.0]),
                                np.array([2.0, 2.0]), np.ones(2), 3)
    assert as_pairs(chain.most_likely_segments(horizon=10)) == [(0, 2), (1, 8)]   # 2 + hold of 6
    assert as_pairs(chain.most_likely_segments()) == [(0, 2), (1, 2)]


def test_viterbi_raises_when_no_sequence_fills_the_horizon():
    # 0 -> 1, and 1 is never left: no end, and at most 6 steps of stays.
    with np.errstate(divide="ignore"):
        chain = SemiMarkovChain(np.log([1.0, 0]), np.log([[0, 1.0], [0, 0]]), np.log([0, 0]),
                                np.array([2.0, 2.0]), np.ones(2), 3)
    with pytest.raises(ValueError, match="fills a horizon of 10"):
        chain.most_likely_segments(horizon=10)
    with pytest.raises(ValueError, match="reaches the end"):
        chain.most_likely_segments()


def test_fitted_max_duration_covers_every_observed_stay():
    labels = [np.repeat([0, 1], [10, 10])] * 100 + [np.repeat([0, 1], [30, 10])]
    chain = fit_semi_markov(labels, 2)
    assert chain.max_duration >= 30
    assert np.isfinite(chain.log_duration_pmf[0, 29])


@pytest.mark.parametrize("field, value, message", [
    ("log_initial", np.array([np.nan, 0.0]), "log_initial"),
    ("log_exit", np.array([0.0, np.nan]), "log_exit"),
    ("duration_mean", np.array([2.0, 2.0, 2.0]), "duration_mean"),
    ("duration_mean", np.array([np.nan, 2.0]), "finite"),
    ("max_duration", 2.5, "max_duration"),
])
def test_chain_rejects_nan_wrong_shapes_and_fractional_max_duration(field, value, message):
    with np.errstate(divide="ignore"):
        parts = dict(log_initial=np.log([1.0, 0]), log_transition=np.log([[0, 1.0], [0, 0]]),
                     log_exit=np.log([0, 1.0]), duration_mean=np.array([2.0, 2.0]),
                     duration_std=np.ones(2), max_duration=3)
    parts[field] = value
    with pytest.raises(ValueError, match=message):
        SemiMarkovChain(**parts)


# --- fit_semi_markov: counts ------------------------------------------------------------------------

def test_fit_semi_markov_counts_on_hand_written_labels():
    labels = [
        [0, 0, 0, 1, 1, 2, 2, 2, 2],   # 0(3) 1(2) 2(4) exit
        [0, 0, 1, 1, 1, 1, 2, 2],      # 0(2) 1(4) 2(2) exit
        [0, 2, 2, 2, 1, 1, 1],         # 0(1) 2(3) 1(3) exit
        [1, 1, 0, 0, 0, 0],            # 1(2) 0(4) exit
        [],                            # ignored
    ]
    chain = fit_semi_markov([np.array(s, dtype=int) for s in labels], 4, duration_prior_var=1.0)
    p = lambda lp: np.exp(lp)  # noqa: E731
    np.testing.assert_allclose(p(chain.log_initial), [3 / 4, 1 / 4, 0, 0])
    # leaving 0: ->1 twice, ->2 once, exit once; leaving 1: ->2 twice, ->0 once, exit once;
    # leaving 2: ->1 once, exit twice; component 3 never seen.
    np.testing.assert_allclose(p(chain.log_transition), [[0, 2 / 4, 1 / 4, 0],
                                                         [1 / 4, 0, 2 / 4, 0],
                                                         [0, 1 / 3, 0, 0],
                                                         [0, 0, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(p(chain.log_exit), [1 / 4, 1 / 4, 2 / 3, 0], atol=1e-15)
    assert np.all(np.diag(chain.log_transition) == -np.inf)
    rows = logsumexp(np.column_stack([chain.log_transition, chain.log_exit]), axis=1)
    np.testing.assert_allclose(rows[:3], 0.0, atol=1e-12)
    # durations: mean of the stays, variance with one pseudo-stay of variance 1
    stays = {0: [3, 2, 1, 4], 1: [2, 4, 3, 2], 2: [4, 2, 3]}
    for c, s in stays.items():
        s = np.array(s, dtype=float)
        assert chain.duration_mean[c] == pytest.approx(s.mean())
        assert chain.duration_std[c] ** 2 == pytest.approx((np.sum((s - s.mean()) ** 2) + 1) / (len(s) + 1))
    assert chain.duration_mean[3] == 1.0 and chain.duration_std[3] == 1.0  # prior only
    expected_max = int(np.ceil(np.max(chain.duration_mean + 4 * chain.duration_std)))
    assert chain.max_duration == expected_max


def test_fit_semi_markov_single_stay_gets_the_prior_spread():
    chain = fit_semi_markov([np.zeros(7, dtype=int)], 1, duration_prior_var=4.0)
    assert chain.duration_mean[0] == 7.0
    assert chain.duration_std[0] == pytest.approx(np.sqrt(4.0 / 2))
    assert chain.log_initial[0] == 0.0 and chain.log_exit[0] == 0.0


def test_fit_semi_markov_respects_an_explicit_max_duration():
    assert fit_semi_markov([np.array([0, 0, 1])], 2, max_duration=9).max_duration == 9


def test_fit_semi_markov_needs_a_labelled_demonstration():
    with pytest.raises(ValueError):
        fit_semi_markov([np.array([], dtype=int)], 2)
    with pytest.raises(ValueError):
        fit_semi_markov([], 2)


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(1, 4), n=st.integers(1, 6))
@SETTINGS
def test_fit_semi_markov_rows_are_distributions(seed, k, n):
    rng = np.random.default_rng(seed)
    labels = [rng.integers(0, k, rng.integers(1, 30)) for _ in range(n)]
    chain = fit_semi_markov(labels, k)
    seen = np.zeros(k, dtype=bool)
    for s in labels:
        seen[np.unique(s)] = True
    np.testing.assert_allclose(logsumexp(chain.log_initial), 0.0, atol=1e-12)
    rows = logsumexp(np.column_stack([chain.log_transition, chain.log_exit]), axis=1)
    np.testing.assert_allclose(rows[seen], 0.0, atol=1e-12)
    assert np.all(np.diag(chain.log_transition) == -np.inf)
    assert np.all(chain.duration_std > 0)


# --- TP-HSMM learned from a known left-right HSMM ----------------------------------------------------

DURATION_MEAN = np.array([10.0, 20.0, 15.0])
DURATION_STD = np.array([2.0, 3.0, 1.5])
N_DEMOS = 30


def simulate_durations(rng):
    return np.maximum(1, np.rint(rng.normal(DURATION_MEAN, DURATION_STD))).astype(int)


def rotation2(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def simulate_one_frame(seed=0):
    """Demos ``(T, 1, 3)`` seen from the identity frame, their true labels and durations."""
    rng = np.random.default_rng(seed)
    means = np.array([[0.0, 0, 0], [6, 0, 0], [6, 6, 0]])
    demos, labels, durations = [], [], []
    for _ in range(N_DEMOS):
        d = simulate_durations(rng)
        lab = np.repeat(np.arange(3), d)
        demos.append((means[lab] + 0.3 * rng.standard_normal((len(lab), 3)))[:, None, :])
        labels.append(lab)
        durations.append(d)
    return demos, labels, np.array(durations), means


# Two frames: start and goal; components 0 and 1 are fixed in the start frame, 2 in the goal frame.
START_OFFSET, MIDDLE_OFFSET, GOAL_OFFSET = np.array([1.0, 0]), np.array([6.0, 0]), np.array([-1.0, 0])


def two_frames(start, goal, theta_start, theta_goal):
    return [Frame(rotation2(theta_start), start), Frame(rotation2(theta_goal), goal)]


def world_means(frames):
    (f_start, f_goal) = frames
    return np.array([f_start.to_world(START_OFFSET), f_start.to_world(MIDDLE_OFFSET),
                     f_goal.to_world(GOAL_OFFSET)])


def simulate_two_frames(seed=1):
    rng = np.random.default_rng(seed)
    demos, labels, durations = [], [], []
    for _ in range(N_DEMOS):
        frames = two_frames(rng.uniform(-1, 1, 2), np.array([12.0, 0]) + rng.uniform(-1, 1, 2),
                            rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        d = simulate_durations(rng)
        lab = np.repeat(np.arange(3), d)
        x = world_means(frames)[lab] + 0.2 * rng.standard_normal((len(lab), 2))
        demos.append(np.stack([f.to_local(x) for f in frames], axis=1))
        labels.append(lab)
        durations.append(d)
    return demos, labels, np.array(durations)


def match_components(fitted_means, true_means):
    """``order[i]``: the fitted component closest to true component ``i`` (must be a permutation)."""
    dist = np.linalg.norm(fitted_means[None] - true_means[:, None], axis=-1)
    order = dist.argmin(axis=1)
    assert sorted(order) == [0, 1, 2], f"components do not match the truth one to one: {dist}"
    return order, dist[np.arange(3), order]


def check_recovered_left_right_chain(chain: SemiMarkovChain, order, durations):
    p_init = np.exp(chain.log_initial[order])
    p_trans = np.exp(chain.log_transition[np.ix_(order, order)])
    p_exit = np.exp(chain.log_exit[order])
    np.testing.assert_allclose(p_init, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p_trans, [[0, 1, 0], [0, 0, 1], [0, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(p_exit, [0, 0, 1], atol=1e-12)
    mean, std = chain.duration_mean[order], chain.duration_std[order]
    # against the truth (standard error of a mean of 30 stays: std / 5.5) ...
    np.testing.assert_array_less(np.abs(mean - DURATION_MEAN), 3 * DURATION_STD / np.sqrt(N_DEMOS))
    np.testing.assert_array_less(np.abs(std - DURATION_STD), 0.35 * DURATION_STD)
    # ... and, labels being right, exactly the statistics of the simulated stays
    np.testing.assert_allclose(mean, durations.mean(axis=0), atol=1e-9)
    n = len(durations)
    expected_var = (((durations - durations.mean(axis=0)) ** 2).sum(axis=0) + 1.0) / (n + 1)
    np.testing.assert_allclose(std, np.sqrt(expected_var), atol=1e-9)


def test_fit_tphsmm_recovers_a_known_hsmm_in_one_frame():
    demos, true_labels, durations, means = simulate_one_frame()
    fit = fit_tphsmm(demos, 3, Layout.euclidean(3))
    model = fit.model
    assert isinstance(model, TPHSMM) and model.layout == Layout.euclidean(3)
    order, err = match_components(model.tpgmm.means[:, 0], means)
    assert np.all(err < 0.2)
    for lab, true in zip(fit.labels, true_labels, strict=False):
        np.testing.assert_array_equal(np.argsort(order)[lab], true)
    check_recovered_left_right_chain(model.chain, order, durations)

    # From the first component's mean, the future is the whole skill with its mean durations.
    gmm, segments = model.future_segments(means[0], [Frame.identity(3)])
    np.testing.assert_allclose(gmm.means, model.tpgmm.means[:, 0], atol=1e-9)
    assert [s.component for s in segments] == list(order)
    np.testing.assert_array_less(np.abs([s.duration for s in segments] - DURATION_MEAN), 1.5)
    # Having just entered the middle component, the rest of the skill ...
    past = np.tile(means[0], (int(DURATION_MEAN[0]), 1))
    _, rest = model.future_segments(means[1], [Frame.identity(3)], x_past=past)
    assert [s.component for s in rest] == list(order[1:])
    assert abs(rest[0].duration - DURATION_MEAN[1]) <= 1.5
    # ... and 12 steps into it, only what is left of that stay.
    past = np.vstack([past, np.tile(means[1], (11, 1))])
    _, rest = model.future_segments(means[1], [Frame.identity(3)], x_past=past)
    assert [s.component for s in rest] == list(order[1:])
    assert abs(rest[0].duration - (DURATION_MEAN[1] - 11)) <= 1.5
    _, cut = model.future_segments(means[0], [Frame.identity(3)], horizon=25)
    assert [s.component for s in cut] == list(order[:2]) and sum(s.duration for s in cut) == 25


def test_fit_tphsmm_recovers_a_known_hsmm_in_two_frames():
    demos, true_labels, durations = simulate_two_frames()
    fit = fit_tphsmm(demos, 3, Layout.euclidean(2))
    model = fit.model
    assert model.tpgmm.n_frames == 2
    new_frames = two_frames(np.array([-2.0, 3.0]), np.array([9.0, 5.0]), 0.3, -0.2)
    truth = world_means(new_frames)
    order, err = match_components(model.in_frames(new_frames).means, truth)
    assert np.all(err < 0.2), err
    inverse = np.argsort(order)
    agree = np.mean(np.concatenate([inverse[lab] == true
                                    for lab, true in zip(fit.labels, true_labels, strict=True)]))
    assert agree == 1.0
    check_recovered_left_right_chain(model.chain, order, durations)

    _, segments = model.future_segments(truth[0], new_frames)
    assert [s.component for s in segments] == list(order)
    np.testing.assert_array_less(np.abs([s.duration for s in segments] - DURATION_MEAN), 1.5)


def test_tphsmm_rejects_a_chain_of_another_size():
    demos, *_ = simulate_one_frame()
    tpgmm = fit_tpgmm(np.concatenate(demos), 3, Layout.euclidean(3)).model
    chain = fit_semi_markov([np.array([0, 0, 1])], 2)
    with pytest.raises(ValueError):
        TPHSMM(tpgmm, chain)


def test_time_segmentation_gives_a_left_to_right_model_of_equal_stretches():
    """Demonstrations whose middles differ wildly (here: a random detour) still give one component
    per stretch of time and a chain 0 -> 1 -> ... -> K-1 with durations of the stretches."""
    rng = np.random.default_rng(3)
    layout = Layout.euclidean(2)
    demos = []
    for length in (20, 24, 22, 26):
        s = np.linspace(0, 1, length)
        detour = rng.normal(0, 1.0) * np.sin(np.pi * s)
        demos.append(np.c_[s, detour][:, None, :] + rng.normal(0, 1e-3, (length, 1, 2)))
    fit = fit_tphsmm(demos, 4, layout, segmentation="time")
    for labels, z in zip(fit.labels, demos, strict=True):
        assert np.all(np.diff(labels) >= 0) and labels[0] == 0 and labels[-1] == 3
        assert np.bincount(labels, minlength=4).min() >= len(z) // 4
    chain = fit.model.chain
    assert np.allclose(np.exp(chain.log_initial), np.eye(4)[0])
    assert np.allclose(np.exp(chain.log_transition[:3]), np.eye(4)[1:])
    assert np.allclose(np.exp(chain.log_exit), np.eye(4)[3])
    assert np.allclose(chain.duration_mean, 23 / 4, atol=0.6)


def test_time_segmentation_refuses_demonstrations_shorter_than_the_components():
    demos = [np.zeros((3, 1, 2)) + np.arange(3)[:, None, None] for _ in range(3)]
    with pytest.raises(ValueError, match="cannot be cut into 4"):
        fit_tphsmm(demos, 4, Layout.euclidean(2), segmentation="time")
    with pytest.raises(ValueError, match="segmentation must be"):
        fit_tphsmm(demos, 2, Layout.euclidean(2), segmentation="viterbi")



# --- HSMM EM with durations ----------------------------------------------------------------------

def brute_force_posteriors(chain: SemiMarkovChain, b: np.ndarray):
    """Log-likelihood and expected occupancy, first and last stay, moves and stay lengths of a
    complete sequence (ends with the exit after its last step), over all segmentations."""
    horizon, k = b.shape
    paths = list(segmentations(horizon, k, chain.max_duration))
    tables = duration_tables(chain)
    w = np.array([path_log_weight(chain, p, b=b, tables=tables) + chain.log_exit[p[-1][0]]
                  for p in paths])
    total = logsumexp(w)
    occ, first, last = np.zeros((horizon, k)), np.zeros(k), np.zeros(k)
    moves, stays = np.zeros((k, k)), np.zeros((k, chain.max_duration))
    for path, q in zip(paths, np.exp(w - total), strict=True):
        t = 0
        for i, (c, d) in enumerate(path):
            occ[t:t + d, c] += q
            stays[c, d - 1] += q
            if i:
                moves[path[i - 1][0], c] += q
            t += d
        first[path[0][0]] += q
        last[path[-1][0]] += q
    return total, occ, first, last, moves, stays


@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(2, 3), dmax=st.integers(2, 4),
       horizon=st.integers(4, 6), acyclic=st.booleans())
@SETTINGS
def test_posteriors_match_brute_force_enumeration(seed, k, dmax, horizon, acyclic):
    rng = np.random.default_rng(seed)
    chain = random_chain(rng, k, dmax, acyclic=acyclic)
    b = 2.0 * rng.standard_normal((horizon, k))
    paths = segmentations(horizon, k, dmax)
    if not any(np.isfinite(path_log_weight(chain, p) + chain.log_exit[p[-1][0]]) for p in paths):
        with pytest.raises(ValueError, match="no sequence of stays"):
            chain.posteriors(b)
        return
    total, occ, first, last, moves, stays = brute_force_posteriors(chain, b)
    post = chain.posteriors(b)
    assert post.log_likelihood == pytest.approx(total, abs=1e-9)
    for got, want in ((post.occupancy, occ), (post.initial, first), (post.exits, last),
                      (post.transitions, moves), (post.durations, stays)):
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_posteriors_refuse_a_sequence_no_stays_can_fill():
    chain = SemiMarkovChain(**_valid_parts())       # 0 -> 1 -> 2, stays of at most 6 steps
    with pytest.raises(ValueError, match="no sequence of stays"):
        chain.posteriors(np.zeros((19, 3)))


def test_hsmm_em_recovers_stays_that_equal_stretches_of_time_cut_wrongly():
    """The true stays last 10, 20 and 15 steps: equal thirds of time label almost every
    demonstration wrongly, EM with durations labels every step right and finds the durations."""
    demos, true_labels, durations, means = simulate_one_frame()
    layout = Layout.euclidean(3)
    by_time = fit_tphsmm(demos, 3, layout, segmentation="time")
    fit = fit_tphsmm(demos, 3, layout, segmentation="hsmm")
    right = [np.array_equal(a, b) for a, b in zip(fit.labels, true_labels, strict=True)]
    assert all(right)
    assert not any(np.array_equal(a, b) for a, b in zip(by_time.labels, true_labels, strict=True))
    chain = fit.model.chain
    np.testing.assert_allclose(chain.duration_mean, durations.mean(axis=0), atol=0.05)
    np.testing.assert_array_less(np.abs(chain.duration_std - DURATION_STD), 0.35 * DURATION_STD)
    np.testing.assert_allclose(fit.model.tpgmm.means[:, 0], means, atol=0.1)
    trace = fit.tpgmm_fit.trace
    assert trace.converged and trace.objective[-1] == trace.objective.max()
    seq = sum(by_time.model.chain.posteriors(by_time.model.tpgmm.component_log_likelihood(z))
              .log_likelihood for z in demos)
    assert trace.log_likelihood.max() > seq + 100    # nats: far likelier than the equal cut


def test_bic_picks_the_true_number_of_components():
    demos, *_ = simulate_one_frame()
    fit, scores = fit_tphsmm_choosing(demos, (2, 3, 4, 5), Layout.euclidean(3))
    assert fit.model.chain.n_components == 3 == min(scores, key=scores.get)
    assert set(scores) == {2, 3, 4, 5}
    with pytest.raises(ValueError, match="exceeds the shortest"):
        fit_tphsmm_choosing([d[:4] for d in demos], (5, 6), Layout.euclidean(3))


def test_hsmm_em_model_reproduces_an_unseen_synthetic_demonstration():
    """The three-frame synthetic skill: retrieval in the frames of an unseen demonstration
    ends within 1 cm of it, closes the gripper and releases nothing."""
    demos = synthetic.demonstrations(10, 60, seed=0)
    fit = fit_tphsmm([d.local() for d in demos], 8, synthetic.LAYOUT, segmentation="hsmm",
                     reg_covar=1e-5)
    rng = np.random.default_rng(1)
    new = synthetic.demonstrate(synthetic.random_frame_poses(rng), 60, rng)
    gmm, stays = fit.model.future_segments(new.x[0], new.frames, horizon=60)
    means, covariances = stepwise_targets(gmm, stays)
    x = lqt_recursive(new.x[0], means, covariances, synthetic.LAYOUT, dt=0.1).x
    assert np.linalg.norm(x[-1, :3] - new.x[-1, :3]) < 0.01
    assert x[-1, 7] < 0.01 and x[0, 7] > 0.07
