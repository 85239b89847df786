"""Multivariate Gaussians in the log domain and in precision form.

Shapes: ``D`` dimensions, ``K`` Gaussians, ``N`` samples, ``P`` frames. Densities are never
formed in the linear domain: log-pdfs are combined with log-sum-exp, so tiny variances and high
dimensions neither underflow nor overflow.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))


def safe_log(p: np.ndarray) -> np.ndarray:
    """``log(p)`` of probabilities, with ``log(0) = -inf`` and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(p)


def logsumexp(a: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    """``log(sum(exp(a)))`` along ``axis``, stable for large and ``-inf`` entries.

    The same as ``scipy.special.logsumexp`` for real inputs, without its per-call overhead:
    on the (1, 8) array of one model query, scipy takes about 80 us, ``np.logaddexp.reduce``
    1.2 us; on the (600, 8) array of an E-step the max-shifted sum is faster (73 against 120 us).
    """
    a = np.asarray(a, dtype=float)
    if a.size <= 256:
        return np.logaddexp.reduce(a, axis=axis, keepdims=keepdims)
    m = np.max(a, axis=axis, keepdims=True)
    if np.isfinite(m).all():  # the max term contributes exp(0) = 1: no log(0)
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    else:                     # rows of all -inf (or with +inf)
        m = np.where(np.isfinite(m), m, 0.0)
        with np.errstate(divide="ignore"):
            out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)


def regularize(cov: np.ndarray, reg: float | np.ndarray) -> np.ndarray:
    """``cov + diag(reg)`` for ``(..., D, D)`` covariances; ``reg`` is a scalar or ``(D,)`` variances."""
    cov = np.array(cov, dtype=float)
    d = cov.shape[-1]
    cov[..., np.arange(d), np.arange(d)] += np.broadcast_to(reg, (d,))
    return cov


def symmetrize(m: np.ndarray) -> np.ndarray:
    """``(m + m^T) / 2`` over the last two axes."""
    return 0.5 * (m + np.swapaxes(m, -1, -2))


def oas_shrunk(cov: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """The sample covariance ``cov`` (D, D) of ``n`` samples shrunk towards ``mu I`` (``mu`` its
    mean variance) by the oracle approximating shrinkage of Chen, Wiesel, Eldar and Hero (IEEE
    TSP 2010, eq. 23); and the shrinkage in [0, 1]. Few samples spread along a line say little
    about the other directions: their covariance is drawn towards the line's own spread there."""
    d = cov.shape[0]
    tr, tr2 = float(np.trace(cov)), float(np.sum(cov * cov))
    den = (n + 1 - 2 / d) * (tr2 - tr**2 / d)
    rho = 1.0 if den <= 0 else min(1.0, ((1 - 2 / d) * tr2 + tr**2) / den)
    return (1 - rho) * cov + rho * (tr / d) * np.eye(d), rho


def check_covariances(cov: np.ndarray, name: str = "covariances") -> None:
    """Raise ``ValueError`` unless ``cov`` (..., D, D) are finite, symmetric, positive definite."""
    cov = np.asarray(cov)
    if not np.isfinite(cov).all():
        raise ValueError(f"{name} contain non-finite values")
    if not np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-8, atol=1e-12):
        raise ValueError(f"{name} are not symmetric")
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} are not positive definite") from None


def check_weights(weights: np.ndarray, n: int, name: str = "weights") -> None:
    """Raise ``ValueError`` unless ``weights`` are ``n`` non-negative numbers summing to one."""
    w = np.asarray(weights)
    if w.shape != (n,) or not np.isfinite(w).all() or np.any(w < 0) or abs(w.sum() - 1) > 1e-9:
        raise ValueError(f"{name} must be {n} non-negative numbers summing to 1")


def safe_cholesky(m: np.ndarray, *, max_tries: int = 5) -> np.ndarray:
    """Lower Cholesky factors of ``(..., D, D)`` symmetric matrices, with a jitter fallback.

    A matrix that is only positive semi-definite (rank-deficient data, rounding) gets the
    smallest jitter ``eps * mean|diag| * 100**i`` (``i <= max_tries``, so at most about
    ``2e-6 * mean|diag|``) on its diagonal that makes it factorisable. Raises
    ``np.linalg.LinAlgError`` for non-finite entries or a matrix that even the largest jitter
    leaves indefinite (negative eigenvalues beyond rounding).
    """
    m = np.asarray(m, dtype=float)
    if not np.isfinite(m).all():
        raise np.linalg.LinAlgError("matrix has non-finite entries")
    try:
        return np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        pass
    flat = m.reshape(-1, m.shape[-2], m.shape[-1])
    out = np.empty_like(flat)
    eye = np.eye(m.shape[-1])
    for i, a in enumerate(flat):
        scale = max(float(np.mean(np.abs(np.diag(a)))), np.finfo(float).tiny)
        for t in range(max_tries + 1):
            jitter = 0.0 if t == 0 else scale * np.finfo(float).eps * 10.0 ** (2 * t)
            try:
                out[i] = np.linalg.cholesky(a + jitter * eye)
                break
            except np.linalg.LinAlgError:
                continue
        else:
            raise np.linalg.LinAlgError("matrix is not positive semi-definite, even with jitter")
    return out.reshape(m.shape)


def cholesky_with_inverse(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower Cholesky factors ``L`` of ``(..., D, D)`` covariances and their inverses ``L^-1``."""
    lc = safe_cholesky(cov)
    return lc, np.linalg.solve(lc, np.broadcast_to(np.eye(cov.shape[-1]), lc.shape))


def precision_cholesky(cov: np.ndarray) -> np.ndarray:
    """``(..., D, D)`` triangular factor ``F`` of the precision: ``inv(cov) = F @ F.T``.

    With ``cov = Lc @ Lc.T``, ``F = inv(Lc).T`` (upper triangular): no explicit inverse of ``cov``.
    """
    return np.swapaxes(cholesky_with_inverse(cov)[1], -1, -2)


def log_pdf_precision(x: np.ndarray, means: np.ndarray, prec_chol: np.ndarray,
                      quaternion_slices: Sequence[slice] = (),
                      precisions: np.ndarray | None = None,
                      half_logdet: np.ndarray | None = None) -> np.ndarray:
    """Log-densities ``(N, K)`` of samples ``x`` under ``K`` Gaussians given in precision form.

    Parameters
    ----------
    x : ``(N, D)`` or ``(N, K, D)`` (a different copy of each sample per Gaussian).
    means : ``(K, D)``.
    prec_chol : ``(K, D, D)`` triangular factors with ``precision_k = F_k @ F_k.T``.
    quaternion_slices : blocks of ``x`` that are quaternions, counted with their better sign
        (:func:`folded_deviations`). ``precisions`` and ``half_logdet`` (``half_log_det`` of
        ``prec_chol``) may be passed if already known.
    """
    x = np.asarray(x, dtype=float)
    xk = x[None] if x.ndim == 2 else np.swapaxes(x, 0, 1)                  # (1 or K, N, D)
    _, y = folded_deviations(xk, means[:, None, :], prec_chol, quaternion_slices, precisions)
    maha = np.sum(y * y, axis=-1).T
    half_logdet = half_log_det(prec_chol) if half_logdet is None else half_logdet
    return half_logdet - 0.5 * (means.shape[-1] * LOG_2PI + maha)


def folded_deviations(x: np.ndarray, means: np.ndarray, prec_chol: np.ndarray,
                      quaternion_slices: Sequence[slice], precisions: np.ndarray | None = None,
                      out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Deviations from Gaussian means with every quaternion taken with its better sign.

    ``q`` and ``-q`` are one rotation, so a sample's quaternion blocks are flipped in the
    pattern that gives the smallest Mahalanobis distance to the mean: the density of a state is
    that of its best representative. Shapes broadcast like ``x - means``; ``prec_chol``
    (..., D, D) are triangular factors ``F`` of the precisions (``Lambda = F F^T``, pass
    ``precisions`` if already known). ``out`` receives ``diff`` if given (a loop over the same
    shapes saves the allocations).

    Returns ``diff`` (the signed sample minus the mean) and ``y = diff @ F``, whose squared norm
    is the Mahalanobis distance.
    """
    diff = np.subtract(x, means, out=out)
    blocks = tuple(quaternion_slices)
    if not blocks:
        return diff, diff @ prec_chol
    prec = prec_chol @ np.swapaxes(prec_chol, -1, -2) if precisions is None else precisions
    # Flipping the blocks in a set S (d -> d - 2 sum_S x_b) changes the distance by
    # 4 (sum_{b in S} a_b + 2 sum_{b < c in S} c_bc), a_b = x_b'L_bb x_b - x_b'(L d)_b and
    # c_bc = x_b' L_bc x_c.
    a = np.stack([np.einsum("...i,...i->...", x[..., qs] @ np.ascontiguousarray(prec[..., qs, qs])
                            - diff @ np.ascontiguousarray(prec[..., :, qs]), x[..., qs])
                  for qs in blocks], axis=-1)                                  # (..., B)
    if len(blocks) == 1:
        flips = a < 0
    else:
        patterns = np.array(list(itertools.product((0.0, 1.0), repeat=len(blocks))))  # (2^B, B)
        change = a @ patterns.T
        for (b, qb), (c, qc) in itertools.combinations(enumerate(blocks), 2):
            cross = np.einsum("...i,...i->...", x[..., qb] @ np.ascontiguousarray(prec[..., qb, qc]),
                              x[..., qc])
            change = change + 2.0 * cross[..., None] * (patterns[:, b] * patterns[:, c])
        flips = patterns[np.argmin(change, axis=-1)] > 0                        # (..., B)
    for b, qs in enumerate(blocks):
        if flips[..., b].any():
            idx = np.nonzero(np.broadcast_to(flips[..., b], diff.shape[:-1])) + (qs,)
            diff[idx] -= 2.0 * np.broadcast_to(x, diff.shape)[idx]
    return diff, diff @ prec_chol


def half_log_det(tri: np.ndarray) -> np.ndarray:
    """``log|F|`` of triangular factors ``F`` (..., D, D): half the log-determinant of ``F F^T``."""
    return np.log(np.diagonal(tri, axis1=-2, axis2=-1)).sum(-1)


def log_pdf(x: np.ndarray, means: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Log-densities ``(N, K)`` of samples ``x`` (N, D) under Gaussians ``(K, D)``, ``(K, D, D)``."""
    return log_pdf_precision(x, means, precision_cholesky(covariances))


def log_responsibilities(log_lik: np.ndarray, log_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior log-responsibilities ``(N, K)`` and log-evidence ``(N,)`` of a mixture.

    ``log_lik`` (N, K) are per-component log-likelihoods, ``log_weights`` (K,) log-priors.
    """
    joint = log_lik + log_weights
    log_evidence = logsumexp(joint, axis=1)
    return joint - log_evidence[:, None], log_evidence


def product(means: np.ndarray, precisions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Product of Gaussians over axis 0, in precision form.

    ``means`` (P, ..., D) and ``precisions`` (P, ..., D, D) give the renormalised product
    ``N(mu, inv(Lambda))`` with ``Lambda = sum_p Lambda_p`` and
    ``mu = inv(Lambda) sum_p Lambda_p mu_p``; returns ``(mu (..., D), Lambda (..., D, D))``.
    It holds for Gaussians from any invertible frame transform, orthogonal or not
    (``Lambda_p = A^-T Lambda_local A^-1``); ``Lambda`` is symmetric up to rounding.
    """
    lam = precisions.sum(axis=0)
    eta = (precisions @ means[..., None]).sum(axis=0)
    return np.linalg.solve(lam, eta)[..., 0], lam
