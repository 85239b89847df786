"""Tests for skillcell.models.gmm (world-frame mixtures) and skillcell.models.gmr (regression)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from skillcell.models.frames import Layout, normalize_quaternion
from skillcell.models.gmm import GMM
from skillcell.models.gmr import condition, regress

SETTINGS = settings(max_examples=30, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_spd(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    m = rng.normal(size=(d, d))
    return scale * (m @ m.T / d + 0.1 * np.eye(d))


def random_gmm_parts(rng: np.random.Generator, k: int, d: int):
    weights = rng.dirichlet(np.ones(k))
    means = rng.normal(size=(k, d)) * 2
    covs = np.stack([random_spd(rng, d, scale=rng.uniform(0.2, 2.0)) for _ in range(k)])
    return weights, means, covs


def brute_log_pdf(x, weights, means, covs):
    return logsumexp([np.log(w) + multivariate_normal(m, c).logpdf(x)
                      for w, m, c in zip(weights, means, covs, strict=True)], axis=0)


# --------------------------------------------------------------------------- GMM


@SETTINGS
@given(seed=seeds, k=st.integers(1, 4), d=st.integers(1, 5))
def test_gmm_log_pdf_matches_brute_force(seed, k, d):
    rng = np.random.default_rng(seed)
    weights, means, covs = random_gmm_parts(rng, k, d)
    gmm = GMM(weights * 3.0, means, covariances=covs)  # weights are normalised
    np.testing.assert_allclose(gmm.weights, weights)
    x = rng.normal(size=(8, d)) * 3
    np.testing.assert_allclose(gmm.log_pdf(x), np.atleast_1d(brute_log_pdf(x, weights, means, covs)),
                               rtol=1e-9, atol=1e-9)
    resp = np.exp(gmm.log_responsibilities(x))
    np.testing.assert_allclose(resp.sum(axis=1), 1.0)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 3), d=st.integers(1, 5))
def test_gmm_from_precisions_equals_gmm_from_covariances(seed, k, d):
    rng = np.random.default_rng(seed)
    weights, means, covs = random_gmm_parts(rng, k, d)
    by_cov = GMM(weights, means, covariances=covs)
    by_prec = GMM(weights, means, precisions=np.linalg.inv(covs))
    x = rng.normal(size=(6, d)) * 2
    np.testing.assert_allclose(by_prec.log_pdf(x), by_cov.log_pdf(x), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(by_prec.covariances, covs, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(by_cov.precisions, np.linalg.inv(covs), rtol=1e-8, atol=1e-10)


def test_gmm_pose_block_is_sign_invariant():
    rng = np.random.default_rng(0)
    layout = Layout.pose_and(1)
    k = 3
    means = rng.normal(size=(k, 8))
    means[:, 3:7] = normalize_quaternion(means[:, 3:7])
    covs = np.stack([random_spd(rng, 8, scale=0.05) for _ in range(k)])
    weights = rng.dirichlet(np.ones(k))
    gmm = GMM(weights, means, covariances=covs, layout=layout)
    x = means[rng.integers(k, size=20)] + rng.normal(size=(20, 8)) * 0.1
    flipped = x * layout.quaternion_flip(0)
    np.testing.assert_allclose(gmm.log_pdf(flipped), gmm.log_pdf(x), rtol=1e-12)
    np.testing.assert_allclose(gmm.log_responsibilities(flipped), gmm.log_responsibilities(x), atol=1e-10)
    # The same Gaussians written with the other quaternion sign (mean and covariance flipped).
    s = layout.quaternion_flip(0)
    gmm_neg = GMM(weights, means * s, covariances=covs * np.outer(s, s), layout=layout)
    np.testing.assert_allclose(gmm_neg.log_pdf(x), gmm.log_pdf(x), rtol=1e-12)
    # The same numbers read as plain coordinates are not sign invariant: the layout does it.
    plain = GMM(weights, means, covariances=covs)
    assert np.all(plain.log_pdf(flipped) < plain.log_pdf(x) - 1.0)


def test_gmm_sample_moments():
    rng = np.random.default_rng(1)
    weights = np.array([0.2, 0.5, 0.3])
    means = np.array([[0.0, 0.0, 0.0], [3.0, -1.0, 2.0], [-2.0, 4.0, 1.0]])
    covs = np.stack([random_spd(rng, 3) for _ in range(3)])
    gmm = GMM(weights, means, covariances=covs)
    x = gmm.sample(100_000, np.random.default_rng(123))
    assert x.shape == (100_000, 3)
    mix_mean = weights @ means
    mix_cov = sum(w * (c + np.outer(m - mix_mean, m - mix_mean))
                  for w, m, c in zip(weights, means, covs, strict=True))
    np.testing.assert_allclose(x.mean(axis=0), mix_mean, atol=0.03)
    np.testing.assert_allclose(np.cov(x.T), mix_cov, atol=0.06)
    # The generator carries the seed.
    np.testing.assert_array_equal(gmm.sample(10, np.random.default_rng(5)),
                                  gmm.sample(10, np.random.default_rng(5)))
    # Component labels are drawn with the weights.
    labels = np.argmax(gmm.log_responsibilities(x), axis=1)
    np.testing.assert_allclose(np.bincount(labels, minlength=3) / len(x), weights, atol=0.02)


def test_gmm_tiny_variances_in_high_dimension():
    d = 64
    means = np.stack([np.zeros(d), np.full(d, 2e-4)])
    gmm = GMM([0.5, 0.5], means, covariances=np.stack([1e-10 * np.eye(d)] * 2))
    x = np.full((2, d), 1e-4)
    x[1, 0] += 1e-5
    lp = gmm.log_pdf(x)
    resp = np.exp(gmm.log_responsibilities(x))
    assert np.isfinite(lp).all() and np.isfinite(resp).all()
    np.testing.assert_allclose(resp[0], [0.5, 0.5])
    with np.errstate(all="ignore"):
        linear = np.exp(gmm.component_log_pdf(x)) * gmm.weights
        assert not np.isfinite(linear / linear.sum(axis=1, keepdims=True)).any()


def test_gmm_marginal():
    rng = np.random.default_rng(2)
    weights, means, covs = random_gmm_parts(rng, 2, 4)
    marg = GMM(weights, means, covariances=covs).marginal([0, 2])
    x = rng.normal(size=(5, 2))
    dims = np.array([0, 2])
    np.testing.assert_allclose(
        marg.log_pdf(x), brute_log_pdf(x, weights, means[:, dims], covs[:, dims[:, None], dims]), rtol=1e-9)


@pytest.mark.parametrize("kwargs", [
    dict(weights=[0.5, -0.1], covariances=np.stack([np.eye(2)] * 2)),
    dict(weights=[0.5], covariances=np.stack([np.eye(2)] * 2)),
    dict(weights=[0.0, 0.0], covariances=np.stack([np.eye(2)] * 2)),
    dict(weights=[0.5, np.nan], covariances=np.stack([np.eye(2)] * 2)),
    dict(weights=[0.5, 0.5]),
    dict(weights=[0.5, 0.5], covariances=np.stack([np.eye(2)] * 2), precisions=np.stack([np.eye(2)] * 2)),
    dict(weights=[0.5, 0.5], covariances=np.stack([np.eye(2)] * 2), layout=Layout.euclidean(3)),
    dict(weights=[0.5, 0.5], covariances=np.stack([np.eye(3)] * 2)),
    dict(weights=[0.5, 0.5], covariances=np.stack([np.eye(2), np.diag([1.0, -1.0])])),
])
def test_gmm_validation(kwargs):
    weights = kwargs.pop("weights")
    with pytest.raises(ValueError):
        GMM(weights, np.zeros((2, 2)), **kwargs)


# --------------------------------------------------------------------------- GMR


def test_condition_single_gaussian_is_textbook():
    rng = np.random.default_rng(3)
    d = 5
    mu = rng.normal(size=d)
    S = random_spd(rng, d)
    in_dims, out_dims = [0, 3], [1, 2, 4]
    x_in = rng.normal(size=2)
    cond = condition(GMM([1.0], mu[None], covariances=S[None]), x_in, in_dims, out_dims)
    ii = S[np.ix_(in_dims, in_dims)]
    oi = S[np.ix_(out_dims, in_dims)]
    oo = S[np.ix_(out_dims, out_dims)]
    expected_mean = mu[out_dims] + oi @ np.linalg.inv(ii) @ (x_in - mu[in_dims])
    expected_cov = oo - oi @ np.linalg.inv(ii) @ oi.T
    assert cond.n_components == 1 and cond.dim == 3
    np.testing.assert_allclose(cond.weights, [1.0])
    np.testing.assert_allclose(cond.means[0], expected_mean, rtol=1e-10)
    np.testing.assert_allclose(cond.covariances[0], expected_cov, rtol=1e-10, atol=1e-12)
    # Cross-check with the joint density: log p(y | x) = log p(x, y) - log p(x).
    y = rng.normal(size=(4, 3))
    joint = np.zeros((4, d))
    joint[:, in_dims] = x_in
    joint[:, out_dims] = y
    np.testing.assert_allclose(
        cond.log_pdf(y),
        multivariate_normal(mu, S).logpdf(joint) - multivariate_normal(mu[in_dims], ii).logpdf(x_in),
        rtol=1e-9)


def test_condition_mixture_weights_are_posteriors_of_the_input():
    rng = np.random.default_rng(4)
    weights, means, covs = random_gmm_parts(rng, 3, 3)
    gmm = GMM(weights, means, covariances=covs)
    x_in = np.array([0.3])
    cond = condition(gmm, x_in, [0], [1, 2])
    marg = np.array([w * multivariate_normal(m[0], c[0, 0]).pdf(x_in[0])
                     for w, m, c in zip(weights, means, covs, strict=True)])
    np.testing.assert_allclose(cond.weights, marg / marg.sum(), rtol=1e-9)


def _two_component_2d_gmm():
    weights = np.array([0.4, 0.6])
    means = np.array([[-1.0, 2.0], [1.5, -1.0]])
    covs = np.array([[[1.0, 0.6], [0.6, 0.8]], [[0.7, -0.4], [-0.4, 1.2]]])
    return weights, means, covs


@pytest.mark.parametrize("x", [-2.0, -0.5, 0.0, 0.4, 1.0, 2.5])
def test_regress_matches_numerical_integration(x):
    weights, means, covs = _two_component_2d_gmm()
    gmm = GMM(weights, means, covariances=covs)
    mean, cov = regress(gmm, np.array([[x]]), [0], [1])
    y = np.linspace(-15.0, 15.0, 30001)
    pts = np.column_stack([np.full_like(y, x), y])
    joint = sum(w * multivariate_normal(m, c).pdf(pts) for w, m, c in zip(weights, means, covs, strict=True))
    z = np.trapezoid(joint, y)
    e_y = np.trapezoid(y * joint, y) / z
    var_y = np.trapezoid((y - e_y) ** 2 * joint, y) / z
    assert mean.shape == (1, 1) and cov.shape == (1, 1, 1)
    np.testing.assert_allclose(mean[0, 0], e_y, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(cov[0, 0, 0], var_y, rtol=1e-6)


def test_regress_many_inputs_equals_moments_of_condition():
    rng = np.random.default_rng(5)
    weights, means, covs = random_gmm_parts(rng, 3, 4)
    gmm = GMM(weights, means, covariances=covs)
    x_in = rng.normal(size=(5, 2))
    mean, cov = regress(gmm, x_in, [1, 3], [0, 2])
    assert mean.shape == (5, 2) and cov.shape == (5, 2, 2)
    for n in range(5):
        c = condition(gmm, x_in[n], [1, 3], [0, 2])
        m = c.weights @ c.means
        s = sum(w * (ci + np.outer(mi - m, mi - m))
                for w, mi, ci in zip(c.weights, c.means, c.covariances, strict=True))
        np.testing.assert_allclose(mean[n], m, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(cov[n], s, rtol=1e-9, atol=1e-12)


def test_regress_far_from_the_data_stays_finite():
    """Input marginals underflow in the linear domain; the log-domain weights do not."""
    weights, means, covs = _two_component_2d_gmm()
    gmm = GMM(weights, means, covariances=covs)
    x = 60.0
    log_marg = np.array([np.log(w) + multivariate_normal(m[0], c[0, 0]).logpdf(x)
                         for w, m, c in zip(weights, means, covs, strict=True)])
    with np.errstate(all="ignore"):
        linear = np.exp(log_marg)
        assert np.all(linear == 0.0)
        assert not np.isfinite(linear / linear.sum()).any()
    mean, cov = regress(gmm, np.array([[x]]), [0], [1])
    assert np.isfinite(mean).all() and np.isfinite(cov).all()
    # Expected: the log-domain mixture of the two textbook conditionals.
    r = np.exp(log_marg - logsumexp(log_marg))
    cm = means[:, 1] + covs[:, 1, 0] / covs[:, 0, 0] * (x - means[:, 0])
    cv = covs[:, 1, 1] - covs[:, 1, 0] ** 2 / covs[:, 0, 0]
    e = r @ cm
    np.testing.assert_allclose(mean[0, 0], e, rtol=1e-9)
    np.testing.assert_allclose(cov[0, 0, 0], r @ (cv + (cm - e) ** 2), rtol=1e-9)


def test_invalid_precisions_are_refused():
    with pytest.raises(ValueError, match="precisions must be"):
        GMM(np.ones(1), np.zeros((1, 2)), precisions=np.eye(3)[None])
    with pytest.raises(ValueError, match="positive definite"):
        GMM(np.ones(1), np.zeros((1, 2)), precisions=np.diag([1.0, -1.0])[None])
