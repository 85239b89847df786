"""Tests for skillcell.models.gaussians: log-domain densities, Cholesky fallback, products."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from skillcell.models import gaussians as G

SETTINGS = settings(max_examples=40, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_spd(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    """A random, reasonably conditioned SPD matrix."""
    m = rng.normal(size=(d, d))
    return scale * (m @ m.T / d + 0.1 * np.eye(d))


@SETTINGS
@given(seed=seeds, d=st.integers(1, 6), k=st.integers(1, 3))
def test_log_pdf_matches_scipy(seed, d, k):
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(k, d)) * 2
    covs = np.stack([random_spd(rng, d, scale=rng.uniform(0.1, 5.0)) for _ in range(k)])
    x = rng.normal(size=(7, d)) * 2
    out = G.log_pdf(x, means, covs)
    assert out.shape == (7, k)
    for j in range(k):
        np.testing.assert_allclose(out[:, j], multivariate_normal(means[j], covs[j]).logpdf(x),
                                   rtol=1e-9, atol=1e-9)


def test_log_pdf_precision_accepts_per_component_samples():
    rng = np.random.default_rng(0)
    means = rng.normal(size=(2, 3))
    covs = np.stack([random_spd(rng, 3) for _ in range(2)])
    xk = rng.normal(size=(4, 2, 3))  # a different copy of each sample per component
    out = G.log_pdf_precision(xk, means, G.precision_cholesky(covs))
    for j in range(2):
        np.testing.assert_allclose(out[:, j], multivariate_normal(means[j], covs[j]).logpdf(xk[:, j]),
                                   rtol=1e-10)


def test_precision_cholesky_factors_the_precision():
    rng = np.random.default_rng(1)
    covs = np.stack([random_spd(rng, 4) for _ in range(3)])
    F = G.precision_cholesky(covs)
    np.testing.assert_allclose(F @ np.swapaxes(F, -1, -2), np.linalg.inv(covs), rtol=1e-9, atol=1e-12)
    assert np.allclose(np.tril(F, -1), 0.0)  # upper triangular
    assert np.all(np.diagonal(F, axis1=-2, axis2=-1) > 0)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 5))
def test_log_responsibilities_normalised_and_match_direct(seed, k):
    rng = np.random.default_rng(seed)
    log_lik = rng.normal(size=(9, k)) * 5.0  # moderate: the linear domain is fine here
    w = rng.dirichlet(np.ones(k))
    log_resp, log_ev = G.log_responsibilities(log_lik, np.log(w))
    np.testing.assert_allclose(logsumexp(log_resp, axis=1), 0.0, atol=1e-12)
    joint = np.exp(log_lik) * w
    np.testing.assert_allclose(np.exp(log_resp), joint / joint.sum(axis=1, keepdims=True), rtol=1e-10)
    np.testing.assert_allclose(log_ev, np.log(joint.sum(axis=1)), rtol=1e-10)


def test_log_responsibilities_tolerate_a_zero_weight():
    log_resp, log_ev = G.log_responsibilities(np.zeros((3, 2)), np.array([0.0, -np.inf]))
    np.testing.assert_allclose(np.exp(log_resp), [[1.0, 0.0]] * 3)
    np.testing.assert_allclose(log_ev, 0.0)


@SETTINGS
@given(seed=seeds, shift=st.sampled_from([0.0, 800.0, -800.0]))
def test_logsumexp_matches_scipy_and_does_not_overflow(seed, shift):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(4, 5)) * 10 + shift
    a[0, 1] = -np.inf
    for axis in (0, 1, -1, (0, 1)):
        np.testing.assert_allclose(G.logsumexp(a, axis=axis), logsumexp(a, axis=axis), rtol=1e-12)
    np.testing.assert_allclose(G.logsumexp(a, axis=1, keepdims=True), logsumexp(a, axis=1, keepdims=True),
                               rtol=1e-12)


def test_logsumexp_extremes():
    big = np.array([1000.0, 1000.0])
    with np.errstate(all="ignore"):
        assert np.isinf(np.log(np.sum(np.exp(big))))  # the naive formula overflows
        assert np.log(np.sum(np.exp(-big))) == -np.inf  # ... and underflows
    assert G.logsumexp(big) == pytest.approx(1000.0 + np.log(2.0), rel=1e-15)
    assert G.logsumexp(-big) == pytest.approx(-1000.0 + np.log(2.0), rel=1e-15)
    # A row of zero probabilities is -inf, without a warning (warnings are errors here).
    np.testing.assert_array_equal(G.logsumexp(np.array([[-np.inf, -np.inf], [0.0, -np.inf]]), axis=1),
                                  [-np.inf, 0.0])
    assert G.logsumexp(np.array([np.inf, 0.0])) == np.inf


def test_check_covariances_and_weights():
    G.check_covariances(np.stack([np.eye(2), 2 * np.eye(2)]))
    for bad in (np.array([[1.0, 0.5], [0.4, 1.0]]), np.diag([1.0, -1.0]), np.diag([1.0, np.nan])):
        with pytest.raises(ValueError):
            G.check_covariances(bad)
    G.check_weights(np.array([0.25, 0.75]), 2)
    for bad in (np.array([0.5, 0.6]), np.array([1.5, -0.5]), np.array([1.0]), np.array([np.nan, 1.0])):
        with pytest.raises(ValueError):
            G.check_weights(bad, 2)


@pytest.mark.parametrize("variance, offset, failure", [
    (1e-10, 1e-4, "underflow"),  # every density below the smallest double: 0 / 0
    (1e-12, 0.0, "overflow"),    # densities above the largest double: inf / inf
])
def test_tiny_variances_in_high_dimension_stay_finite(variance, offset, failure):
    d = 64
    means = np.stack([np.zeros(d), np.full(d, 2 * offset + 1e-6)])
    covs = np.stack([variance * np.eye(d)] * 2)
    rng = np.random.default_rng(2)
    x = offset + 1e-6 * rng.random((3, d))
    log_w = np.log(np.array([0.3, 0.7]))

    log_lik = G.log_pdf(x, means, covs)
    # Closed form of an isotropic Gaussian, computed independently.
    sq = ((x[:, None, :] - means[None]) ** 2).sum(-1)
    expected = -0.5 * d * np.log(2 * np.pi * variance) - 0.5 * sq / variance
    np.testing.assert_allclose(log_lik, expected, rtol=1e-9)
    log_resp, log_ev = G.log_responsibilities(log_lik, log_w)
    assert np.isfinite(log_lik).all() and np.isfinite(log_resp).all() and np.isfinite(log_ev).all()
    np.testing.assert_allclose(np.exp(log_resp).sum(axis=1), 1.0)
    # Responsibility ratio in closed form: log r0 - log r1 = log w0 - log w1 - (sq0 - sq1) / (2 var).
    np.testing.assert_allclose(log_resp[:, 0] - log_resp[:, 1],
                               log_w[0] - log_w[1] - 0.5 * (sq[:, 0] - sq[:, 1]) / variance, rtol=1e-6)

    # The linear-domain computation really does fail on these numbers.
    with np.errstate(all="ignore"):
        dens = np.exp(log_lik)
        resp_linear = dens * np.exp(log_w) / (dens * np.exp(log_w)).sum(axis=1, keepdims=True)
    if failure == "underflow":
        assert np.all(dens == 0.0)
    else:
        assert np.all(np.isinf(dens))
    assert not np.isfinite(resp_linear).any()


def test_safe_cholesky_handles_rank_deficient_psd():
    V = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 2.0], [1.0, 2.0]])
    m = V @ V.T  # PSD of rank 2 in 4-D, exact in floating point
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(m)
    L = G.safe_cholesky(m)
    assert np.isfinite(L).all()
    assert np.allclose(np.triu(L, 1), 0.0)
    np.testing.assert_allclose(L @ L.T, m, atol=1e-8)


def test_safe_cholesky_batch_mixes_good_and_rank_deficient():
    rng = np.random.default_rng(3)
    good = random_spd(rng, 3)
    bad = np.ones((3, 3))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(np.stack([good, bad]))
    L = G.safe_cholesky(np.stack([good, bad]))
    np.testing.assert_allclose(L[0], np.linalg.cholesky(good), rtol=1e-12)  # no jitter when not needed
    np.testing.assert_allclose(L[1] @ L[1].T, bad, atol=1e-8)
    np.testing.assert_array_equal(G.safe_cholesky(good), np.linalg.cholesky(good))


def test_safe_cholesky_jitter_is_small_for_rounding_errors():
    rng = np.random.default_rng(7)
    V = rng.normal(size=(5, 2))
    m = V @ V.T - 1e-14 * np.eye(5)  # PSD up to rounding, slightly indefinite
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(m)
    L = G.safe_cholesky(m)
    np.testing.assert_allclose(L @ L.T, m, atol=1e-9)


def test_safe_cholesky_rejects_indefinite():
    with pytest.raises(np.linalg.LinAlgError):
        G.safe_cholesky(np.diag([1.0, -1.0]))


def test_safe_cholesky_rejects_non_finite():
    with pytest.raises(np.linalg.LinAlgError):
        G.safe_cholesky(np.array([[1.0, np.nan], [np.nan, 1.0]]))


def test_log_pdf_of_rank_deficient_covariance_is_finite():
    """The Cholesky fallback is what lets degenerate data (a constant coordinate) be evaluated."""
    cov = np.diag([1.0, 0.0])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(cov)
    out = G.log_pdf(np.zeros((1, 2)), np.zeros((1, 2)), cov[None])
    assert np.isfinite(out).all()


@SETTINGS
@given(seed=seeds, n_gauss=st.integers(1, 4), d=st.integers(1, 4))
def test_product_is_proportional_to_product_of_densities(seed, n_gauss, d):
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n_gauss, d)) * 2
    covs = np.stack([random_spd(rng, d, scale=rng.uniform(0.2, 3.0)) for _ in range(n_gauss)])
    mu, lam = G.product(means, np.linalg.inv(covs))
    assert mu.shape == (d,) and lam.shape == (d, d)
    np.testing.assert_allclose(lam, lam.T)
    x = rng.normal(size=(6, d)) * 3
    brute = sum(multivariate_normal(means[p], covs[p]).logpdf(x) for p in range(n_gauss))
    brute = np.atleast_1d(brute)
    ours = np.atleast_1d(multivariate_normal(mu, np.linalg.inv(lam)).logpdf(x))
    diff = brute - ours
    np.testing.assert_allclose(diff, diff[0], atol=1e-8 * (1 + np.abs(brute).max()))


def test_product_batched_and_single():
    rng = np.random.default_rng(4)
    means = rng.normal(size=(3, 2, 4))  # P=3 frames, K=2 components
    covs = np.stack([np.stack([random_spd(rng, 4) for _ in range(2)]) for _ in range(3)])
    prec = np.linalg.inv(covs)
    mu, lam = G.product(means, prec)
    assert mu.shape == (2, 4) and lam.shape == (2, 4, 4)
    for k in range(2):
        lam_k = prec[:, k].sum(0)
        np.testing.assert_allclose(lam[k], lam_k, rtol=1e-12)
        eta_k = sum(prec[p, k] @ means[p, k] for p in range(3))
        np.testing.assert_allclose(mu[k], np.linalg.inv(lam_k) @ eta_k,
                                   rtol=1e-9)
    # the product of one Gaussian is that Gaussian
    mu1, lam1 = G.product(means[:1, 0], prec[:1, 0])
    np.testing.assert_allclose(mu1, means[0, 0], rtol=1e-10)
    np.testing.assert_allclose(lam1, prec[0, 0], rtol=1e-12)


def test_regularize_adds_to_the_diagonal():
    rng = np.random.default_rng(6)
    cov = np.stack([random_spd(rng, 3) for _ in range(2)])
    before = cov.copy()
    out = G.regularize(cov, 0.5)
    np.testing.assert_allclose(out - cov, np.broadcast_to(0.5 * np.eye(3), (2, 3, 3)))
    reg = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(G.regularize(cov, reg) - cov, np.broadcast_to(np.diag(reg), (2, 3, 3)))
    np.testing.assert_array_equal(cov, before)  # the input is not modified
    # Regularising a singular matrix makes it factorisable without jitter.
    np.linalg.cholesky(G.regularize(np.ones((3, 3)), 1e-6))


def test_symmetrize():
    m = np.array([[1.0, 2.0], [4.0, 3.0]])
    np.testing.assert_array_equal(G.symmetrize(m), [[1.0, 3.0], [3.0, 3.0]])


@pytest.mark.parametrize("n_blocks", [1, 2, 3])
def test_folded_deviations_take_the_best_sign_pattern(n_blocks):
    """Against brute force over all 2^B sign patterns, with correlated quaternion blocks."""
    import itertools

    rng = np.random.default_rng(n_blocks)
    d = 4 * n_blocks + 1
    blocks = [slice(4 * b, 4 * b + 4) for b in range(n_blocks)]
    means = rng.normal(size=(5, d))
    covs = np.stack([random_spd(rng, d) for _ in range(5)])
    x = rng.normal(size=(40, d))
    f = G.precision_cholesky(covs)
    diff, y = G.folded_deviations(x[None], means[:, None], f, blocks)
    maha = np.sum(y * y, axis=-1)
    prec = np.linalg.inv(covs)
    best = np.full((5, 40), np.inf)
    for pattern in itertools.product((1.0, -1.0), repeat=n_blocks):
        s = np.ones(d)
        for b, sign in zip(blocks, pattern, strict=True):
            s[b] = sign
        dev = x[None] * s - means[:, None]
        best = np.minimum(best, np.einsum("kni,kij,knj->kn", dev, prec, dev))
    np.testing.assert_allclose(maha, best, rtol=1e-9)
    # diff is the signed sample minus the mean, and y its whitened form
    np.testing.assert_allclose(y, diff @ f, rtol=1e-12)
    signed = diff + means[:, None]
    assert np.all(np.isclose(np.abs(signed), np.abs(x[None])))


def test_oas_shrinks_few_samples_towards_their_mean_spread_and_many_hardly():
    """Two samples in 3-D span a line: their scatter is rank one, and OAS (Chen et al. 2010,
    eq. 23) gives the shrinkage ((1 - 2/d) + 1) / ((n + 1 - 2/d)(1 - 1/d)) = 6/7 for any such
    line. The trace is kept; the result is positive definite. Ten thousand samples of an elongated
    Gaussian are hardly shrunk."""
    rng = np.random.default_rng(8)
    line = rng.normal(size=3)
    two = np.stack([line, -line]) / 2
    scatter = two.T @ two / 2
    shrunk, rho = G.oas_shrunk(scatter, 2)
    assert rho == pytest.approx(6 / 7, rel=1e-12)
    assert np.trace(shrunk) == pytest.approx(np.trace(scatter), rel=1e-12)
    np.linalg.cholesky(shrunk)
    across = np.cross(line, rng.normal(size=3))
    across /= np.linalg.norm(across)
    assert across @ shrunk @ across == pytest.approx(6 / 7 * np.trace(scatter) / 3, rel=1e-9)
    many = rng.normal(size=(10_000, 3)) * [0.1, 1.0, 3.0]
    sample = np.cov(many.T, bias=True)
    kept, rho = G.oas_shrunk(sample, len(many))
    assert rho < 1e-3 and np.allclose(kept, sample, rtol=0.01, atol=1e-3)
    assert not G.oas_shrunk(np.zeros((3, 3)), 1)[0].any()   # nothing spread: nothing to spread
