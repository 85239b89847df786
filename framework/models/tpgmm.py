"""Task-parameterised Gaussian mixture models (paper Sec. III-A; Calinon 2016).

A TP-GMM has ``K`` components, each with a weight and, in each of ``P`` frames, a Gaussian over
the ``D``-dimensional state expressed in that frame. Data are ``Z`` (N, P, D): every sample seen
from every frame (see :func:`skillcell.models.frames.project`). EM shares the responsibilities
across frames. Instantiated with new frames, the model becomes one :class:`~skillcell.models.gmm.GMM`
in the world: each frame's Gaussian is mapped to the world and the ``P`` Gaussians of a component
are multiplied (precision form, valid for any invertible ``A``).

Regularisation is a prior, not a patch: every covariance has a Wishart prior worth one
pseudo-observation of covariance ``diag(reg_covar)``, so the M-step gives
``Sigma = (S_k + diag(reg_covar)) / (N_k + 1)`` and EM maximises the penalised log-likelihood
``sum_n log p(z_n) + log p(Sigma)``, which never decreases from one iteration to the next.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
from scipy.cluster.vq import ClusterError, kmeans2

from skillcell.models import gaussians as G
from skillcell.models.frames import Frame, Layout, align_hemisphere, stack_frames
from skillcell.models.gaussians import logsumexp
from skillcell.models.gmm import GMM

Init = Literal["kbins", "kmeans"]


@dataclass(frozen=True, eq=False)
class TPGMM:
    """Model parameters; fit with :func:`fit_tpgmm`.

    weights : ``(K,)`` priors ``pi_k``.
    means : ``(K, P, D)`` ``mu_k^(p)``, in frame ``p`` coordinates.
    covariances : ``(K, P, D, D)`` ``Sigma_k^(p)``.
    layout : which state dimensions are poses.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    layout: Layout

    def __post_init__(self) -> None:
        k, p, d = self.means.shape
        if self.weights.shape != (k,) or self.covariances.shape != (k, p, d, d):
            raise ValueError(f"inconsistent TP-GMM shapes: weights {self.weights.shape}, "
                             f"means {self.means.shape}, covariances {self.covariances.shape}")
        if self.layout.dim != d:
            raise ValueError(f"layout of dimension {self.layout.dim} for a model of dimension {d}")
        G.check_weights(self.weights, k)
        if not np.isfinite(self.means).all():
            raise ValueError("means contain non-finite values")
        G.check_covariances(self.covariances)

    @property
    def n_components(self) -> int:
        return self.means.shape[0]

    @property
    def n_frames(self) -> int:
        return self.means.shape[1]

    @property
    def dim(self) -> int:
        return self.means.shape[2]

    @cached_property
    def _log_weights(self) -> np.ndarray:
        return _log(self.weights)

    @cached_property
    def _local_precisions(self) -> np.ndarray:
        return G.symmetrize(np.linalg.inv(self.covariances))

    def frame_gaussians(self, frames: Sequence[Frame]) -> tuple[np.ndarray, np.ndarray]:
        """Each frame's Gaussians mapped to the world: means ``(K, P, D)``, precisions ``(K, P, D, D)``.

        ``mu = A mu_local + b`` and ``Lambda = A^-T Lambda_local A^-1``. Quaternion blocks of each
        component are put on the hemisphere of its frame-0 Gaussian, so that the product does not
        mix ``q`` and ``-q``.
        """
        if len(frames) != self.n_frames:
            raise ValueError(f"model has {self.n_frames} frames, got {len(frames)}")
        A, A_inv, b = stack_frames(frames)
        mu = (A @ self.means[..., None])[..., 0] + b
        lam = np.swapaxes(A_inv, -1, -2) @ self._local_precisions @ A_inv
        for block, qs in enumerate(self.layout.quaternion_slices):
            flip = np.einsum("kpd,kd->kp", mu[..., qs], mu[:, 0, qs]) < 0
            if flip.any():
                mu[flip] *= self.layout.quaternion_flip(block)
                lam[flip] *= self.layout.quaternion_flip_outer(block)
        return mu, lam

    def in_frames(self, frames: Sequence[Frame]) -> GMM:
        """The GMM in the world for new task parameters (one :class:`Frame` per model frame).

        Each component is the product of its ``P`` world Gaussians; its quaternion blocks get the
        canonical sign ``qw >= 0``.
        """
        mu, lam = self.frame_gaussians(frames)
        mean, prec = G.product(np.swapaxes(mu, 0, 1), np.swapaxes(lam, 0, 1))
        try:  # a sum of positive definite precisions: the jitter fallback is rarely needed
            chol = np.linalg.cholesky(prec)
        except np.linalg.LinAlgError:
            chol = G.safe_cholesky(prec)
        for block, qs in enumerate(self.layout.quaternion_slices):
            flip = mean[:, qs.stop - 1] < 0
            if flip.any():
                mean[flip] *= self.layout.quaternion_flip(block)
                ss = self.layout.quaternion_flip_outer(block)
                prec[flip] *= ss
                chol[flip] *= ss  # S F S is still lower triangular with a positive diagonal
        return GMM.unchecked(self.weights, self._log_weights, mean, prec, chol, self.layout)

    def component_log_likelihood(self, Z: np.ndarray) -> np.ndarray:
        """``(N, K)`` log-likelihood of local data ``Z`` (N, P, D), summed over frames.

        Each quaternion block of ``z_n^(p)`` is taken on the hemisphere of ``mu_k^(p)``.
        """
        Z = np.asarray(Z, dtype=float)
        n, p, d = Z.shape
        zt = Z.transpose(1, 0, 2)[None]                                     # (1, P, N, D)
        diff = zt - self.means[:, :, None, :]                                # (K, P, N, D)
        for qs in self.layout.quaternion_slices:
            flip = np.sum(zt[..., qs] * self.means[:, :, None, qs], axis=-1) < 0
            diff[..., qs] = np.where(flip[..., None], -zt[..., qs] - self.means[:, :, None, qs],
                                     diff[..., qs])
        prec_chol = G.precision_cholesky(self.covariances)
        y = diff @ prec_chol                                                 # F^T (z - mu)
        maha = np.einsum("kpnd,kpnd->nk", y, y)
        half_logdet = np.log(np.diagonal(prec_chol, axis1=-2, axis2=-1)).sum((-1, -2))
        return half_logdet - 0.5 * (p * d * G.LOG_2PI + maha)

    def log_likelihood(self, Z: np.ndarray) -> np.ndarray:
        """``(N,)`` log-likelihood of local data ``Z`` (N, P, D) under the model."""
        with np.errstate(divide="ignore"):
            return logsumexp(self.component_log_likelihood(Z) + np.log(self.weights), axis=1)


@dataclass(frozen=True)
class EMTrace:
    """How an EM fit went: the objective after each iteration and whether it converged.

    objective : penalised log-likelihood (nats, summed over samples) per iteration.
    log_likelihood : its data term, the plain log-likelihood.
    """

    objective: np.ndarray
    log_likelihood: np.ndarray
    converged: bool

    @property
    def n_iter(self) -> int:
        return len(self.objective)


@dataclass(frozen=True)
class TPGMMFit:
    model: TPGMM
    trace: EMTrace
    responsibilities: np.ndarray  # (N, K), final posterior of each component for each sample


def fit_tpgmm(Z: np.ndarray, n_components: int, layout: Layout, *,
              lengths: Sequence[int] | None = None, init: Init = "kbins",
              reg_covar: float | np.ndarray = 1e-6, tol: float = 1e-6, max_iter: int = 200,
              seed: int = 0) -> TPGMMFit:
    """Fit a TP-GMM to local data by EM.

    Parameters
    ----------
    Z : ``(N, P, D)`` samples seen from each frame; demonstrations concatenated in time order.
    n_components : ``K``.
    layout : pose blocks of the state; their quaternions are put on one hemisphere per frame.
    lengths : sample count of each demonstration (sums to N); ``kbins`` splits each in time.
        Without it, the data are one sequence.
    init : ``"kbins"`` (equal time bins per demonstration) or ``"kmeans"`` (k-means++ on the
        stacked frame coordinates, seeded).
    reg_covar : prior covariance (scalar or ``(D,)``, in the squared units of each dimension).
    tol : stop when the objective gains less than ``tol`` nats per sample.
    max_iter : at most this many EM iterations.
    seed : seeds k-means and the re-seeding of empty components.
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 3 or Z.shape[2] != layout.dim:
        raise ValueError(f"Z must be (N, P, {layout.dim}), got {Z.shape}")
    n, p, d = Z.shape
    if not np.isfinite(Z).all():
        raise ValueError("Z contains non-finite values")
    if not 1 <= n_components <= n:
        raise ValueError(f"need 1 <= n_components <= N={n}, got {n_components}")
    lengths = [n] if lengths is None else [int(t) for t in lengths]
    if sum(lengths) != n or min(lengths) < 1:
        raise ValueError(f"lengths {lengths} do not add up to N={n}")
    Z = np.stack([align_hemisphere(Z[:, f], layout) for f in range(p)], axis=1)
    rng = np.random.default_rng(seed)
    reg = np.broadcast_to(np.asarray(reg_covar, dtype=float), (d,))

    data = _CentredData(Z)
    resp = _initial_responsibilities(Z, n_components, lengths, init, rng)
    weights, means, covs, diff = data.m_step(resp, reg, None)
    objective, data_ll = [], []
    converged = False
    for it in range(max_iter + 1):
        lc = G.safe_cholesky(covs)
        inv_l = np.linalg.solve(lc, np.broadcast_to(np.eye(d), lc.shape))
        log_resp, log_ev = G.log_responsibilities(data.component_log_lik(diff, lc, inv_l),
                                                  _log(weights))
        ll = float(log_ev.sum())
        data_ll.append(ll)
        objective.append(ll + _log_prior(lc, inv_l, reg))
        if it > 0 and objective[-1] - objective[-2] < tol * n:
            converged = True
            break
        if it == max_iter:
            break
        weights, means, covs, diff = data.m_step(np.exp(log_resp), reg, means)
    model = TPGMM(weights, data.uncentre(means), covs, layout)
    trace = EMTrace(np.array(objective), np.array(data_ll), converged)
    return TPGMMFit(model, trace, np.exp(log_resp))


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


class _CentredData:
    """The fixed data of an EM fit, arranged for its two steps.

    Each frame's data are centred on their mean (the model is translation-equivariant) and kept
    frame-major, ``(P, N, D)``, so both steps are batched matrix products over ``(K, P)``.
    Quadratic forms are computed from deviations ``z - mu_k``, never expanded into
    ``z z^T - mu mu^T``, which would cancel catastrophically for tight components far from the
    data mean.
    """

    def __init__(self, Z: np.ndarray) -> None:
        n, p, d = Z.shape
        self.centre = Z.mean(axis=0)                                         # (P, D)
        self.z = np.ascontiguousarray((Z - self.centre).transpose(1, 0, 2))  # (P, N, D)
        self.flat = (Z - self.centre).reshape(n, p * d)

    def uncentre(self, means: np.ndarray) -> np.ndarray:
        return means + self.centre

    def component_log_lik(self, diff: np.ndarray, cov_chol: np.ndarray, inv_l: np.ndarray
                          ) -> np.ndarray:
        """``(N, K)`` log-likelihood summed over frames, from deviations ``diff`` (K, P, N, D).

        ``cov_chol`` (K, P, D, D) are the lower Cholesky factors ``L`` of the covariances and
        ``inv_l`` their inverses; ``|L^-1 (z - mu)|^2`` is the Mahalanobis distance.
        """
        p, d = self.centre.shape
        y = diff @ np.swapaxes(inv_l, -1, -2)                                # (K, P, N, D)
        maha = np.einsum("kpnd,kpnd->nk", y, y)
        half_logdet = np.log(np.diagonal(cov_chol, axis1=-2, axis2=-1)).sum((-1, -2))
        return -half_logdet - 0.5 * (p * d * G.LOG_2PI + maha)

    def m_step(self, resp: np.ndarray, reg: np.ndarray, old_means: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """MAP update: weights (K,), centred means (K, P, D), covariances (K, P, D, D).

        Also returns the deviations ``z - mu_k`` (K, P, N, D), which the next E-step needs.
        """
        k = resp.shape[1]
        p, d = self.centre.shape
        nk = resp.sum(axis=0)
        weights = nk / nk.sum()
        alive = nk > 1e-10 * len(resp)
        means = (resp.T @ self.flat).reshape(k, p, d) / np.where(alive, nk, 1.0)[:, None, None]
        if old_means is not None:
            means = np.where(alive[:, None, None], means, old_means)
        diff = self.z - means[:, :, None, :]                                 # (K, P, N, D)
        scatter = np.swapaxes(diff * resp.T[:, None, :, None], -1, -2) @ diff
        covs = G.regularize(G.symmetrize(scatter), reg) / (nk + 1.0)[:, None, None, None]
        return weights, means, covs, diff


def _log_prior(cov_chol: np.ndarray, inv_l: np.ndarray, reg: np.ndarray) -> float:
    """Wishart log-prior (one pseudo-observation of covariance diag(reg)), up to a constant.

    ``-(1/2) (log|Sigma| + tr(diag(reg) Sigma^-1))`` summed over components and frames;
    ``cov_chol`` are the Cholesky factors ``L`` of the covariances, ``inv_l`` their inverses.
    """
    half_logdet = np.log(np.diagonal(cov_chol, axis1=-2, axis2=-1)).sum()
    prec_diag = np.einsum("...ed,...ed->...d", inv_l, inv_l)                 # diag(L^-T L^-1)
    return float(-half_logdet - 0.5 * np.sum(prec_diag * reg))


def _initial_responsibilities(Z: np.ndarray, k: int, lengths: list[int], init: Init,
                              rng: np.random.Generator) -> np.ndarray:
    n = len(Z)
    if init == "kbins":
        labels = np.concatenate([np.minimum(np.arange(t) * k // t, k - 1) for t in lengths])
    elif init == "kmeans":
        flat = Z.reshape(n, -1)
        scale = flat.std(axis=0)
        flat = flat / np.where(scale > 0, scale, 1.0)
        for _ in range(10):  # k-means++ can leave a cluster empty on unlucky seeds
            try:
                _, labels = kmeans2(flat, k, minit="++", seed=rng, missing="raise")
                break
            except ClusterError:
                continue
        else:
            raise ValueError(f"k-means found fewer than {k} clusters; use fewer components")
    else:
        raise ValueError(f"init must be 'kbins' or 'kmeans', got {init!r}")
    resp = np.zeros((n, k))
    resp[np.arange(n), labels] = 1.0
    for empty in np.flatnonzero(resp.sum(axis=0) == 0):  # more components than distinct data
        resp[rng.integers(n)] = np.eye(k)[empty]
    return resp
