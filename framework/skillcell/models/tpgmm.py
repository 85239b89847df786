"""Task-parameterised Gaussian mixture models (paper Sec. III-A; Calinon 2016).

A TP-GMM has ``K`` components, each with a weight and, in each of ``P`` frames, a Gaussian over
the ``D``-dimensional state expressed in that frame. Data are ``Z`` (N, P, D): every sample seen
from every frame (see :func:`skillcell.models.frames.project`). EM shares the responsibilities
across frames. Instantiated with new frames, the model becomes one :class:`~skillcell.models.gmm.GMM`
in the world: each frame's Gaussian is mapped to the world and the ``P`` Gaussians of a component
are multiplied (precision form, valid for any invertible ``A``).

Regularisation is a prior, not a patch: every covariance has the (improper, inverse-Wishart
type) prior ``p(Sigma) ~ |Sigma|^-1/2 exp(-tr(diag(reg_covar) Sigma^-1) / 2)``, one
pseudo-observation of covariance ``diag(reg_covar)``, so the M-step gives
``Sigma = (S_k + diag(reg_covar)) / (N_k + 1)`` and EM maximises the penalised log-likelihood
``sum_n log p(z_n) + log p(Sigma)``, which never decreases from one iteration to the next.

``q`` and ``-q`` are one rotation: every likelihood takes each quaternion block of a sample with
the sign that is closer to the component's mean (:func:`~skillcell.models.gaussians.folded_deviations`),
in EM and in evaluation alike; with a single pose block this keeps EM monotone.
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
from skillcell.models.gaussians import logsumexp, safe_log
from skillcell.models.gmm import GMM
from skillcell.models.kmeans import kmeans

Init = Literal["kbins", "kmeans", "kmeans++"]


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
        return safe_log(self.weights)

    @cached_property
    def local_precisions(self) -> np.ndarray:
        """``(K, P, D, D)`` the inverse of every local covariance, symmetric."""
        return G.symmetrize(np.linalg.inv(self.covariances))

    @cached_property
    def sign_references(self) -> np.ndarray:
        """``(B, K)`` for each quaternion block, the frame where component k's orientation is
        tightest (largest log-determinant of the block's precision)."""
        refs = [np.linalg.slogdet(self.local_precisions[..., qs, qs])[1].argmax(axis=1)
                for qs in self.layout.quaternion_slices]
        return np.array(refs, dtype=int).reshape(len(refs), self.n_components)

    def frame_gaussians(self, frames: Sequence[Frame]) -> tuple[np.ndarray, np.ndarray]:
        """Each frame's Gaussians mapped to the world: means ``(K, P, D)``, precisions ``(K, P, D, D)``.

        ``mu = A mu_local + b`` and ``Lambda = A^-T Lambda_local A^-1``. Quaternion blocks of each
        component are put on the hemisphere of the component's tightest frame for that block, so
        that the product does not mix ``q`` and ``-q`` (a loose frame's sign would be arbitrary).
        """
        if len(frames) != self.n_frames:
            raise ValueError(f"model has {self.n_frames} frames, got {len(frames)}")
        A, A_inv, b = stack_frames(frames)
        mu = (A @ self.means[..., None])[..., 0] + b
        lam = np.swapaxes(A_inv, -1, -2) @ self.local_precisions @ A_inv
        ks = np.arange(self.n_components)
        for block, qs in enumerate(self.layout.quaternion_slices):
            reference = mu[ks, self.sign_references[block], qs]              # (K, 4)
            flip = np.einsum("kpd,kd->kp", mu[..., qs], reference) < 0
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

        Quaternion blocks count with their better sign, as in the fit.
        """
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 3 or Z.shape[1:] != self.means.shape[1:]:
            raise ValueError(f"Z must be (N, {self.n_frames}, {self.dim}), got {Z.shape}")
        data = CentredData(Z, self.layout)
        return data.e_step(self.means - data.centre, *G.cholesky_with_inverse(self.covariances))[0]

    def log_likelihood(self, Z: np.ndarray) -> np.ndarray:
        """``(N,)`` log-likelihood of local data ``Z`` (N, P, D) under the model."""
        return logsumexp(self.component_log_likelihood(Z) + self._log_weights, axis=1)


def product_in_frames(A: np.ndarray, b: np.ndarray, means: np.ndarray, precisions: np.ndarray,
                      sign_references: np.ndarray, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Product Gaussians in the world of R local Gaussians, each seen from P orthogonal (pose)
    frames ``A`` (R, P, D, D), ``b`` (R, P, D): local means (R, P, D), precisions (R, P, D, D) and,
    per quaternion block, the frame whose sign each keeps (B, R). Means (R, D) and precisions
    (R, D, D), as :meth:`TPGMM.in_frames` gives a component (before the canonical sign of its
    quaternion blocks)."""
    mu = np.einsum("rpij,rpj->rpi", A, means) + b                             # (R, P, D)
    lam = A @ precisions @ np.swapaxes(A, -1, -2)                             # A^-T = A
    rows = np.arange(len(means))
    for block, qs in enumerate(layout.quaternion_slices):
        reference = mu[rows, sign_references[block]][:, qs]                   # (R, 4)
        flip = np.einsum("rpd,rd->rp", mu[..., qs], reference) < 0
        if flip.any():
            mu = np.where(flip[..., None], mu * layout.quaternion_flip(block), mu)
            lam = np.where(flip[..., None, None], lam * layout.quaternion_flip_outer(block), lam)
    prec = lam.sum(axis=1)
    return np.linalg.solve(prec, np.einsum("rpij,rpj->ri", lam, mu)[..., None])[..., 0], prec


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
              lengths: Sequence[int] | None = None, init: Init = "kbins", n_init: int = 1,
              reg_covar: float | np.ndarray = 1e-6, tol: float = 1e-5, max_iter: int = 200,
              seed: int = 0) -> TPGMMFit:
    """Fit a TP-GMM to local data by EM.

    Parameters
    ----------
    Z : ``(N, P, D)`` samples seen from each frame; demonstrations concatenated in time order.
    n_components : ``K``.
    layout : pose blocks of the state; their quaternions are put on one hemisphere per frame.
    lengths : sample count of each demonstration (sums to N); ``kbins`` splits each in time.
        Without it, the data are one sequence.
    init : ``"kbins"`` (equal time bins per demonstration), ``"kmeans"`` (scipy's k-means with
        plain k-means++ seeding and 10 Lloyd iterations) or ``"kmeans++"`` (greedy k-means++
        seeding, Lloyd to convergence: :mod:`skillcell.models.kmeans`), both k-means on the
        stacked frame coordinates scaled to unit variance, seeded.
    n_init : EM runs from this many k-means initialisations (one seeded generator draws them
        all); the fit of the highest objective is kept. Only with a k-means ``init``.
    reg_covar : prior covariance (scalar or ``(D,)``, in the squared units of each dimension).
    tol : stop when the objective gains less than ``tol`` nats per sample (scikit-learn's
        GaussianMixture uses 1e-3 on the mean log-likelihood).
    max_iter : at most this many EM iterations.
    seed : seeds k-means, and the sample given to a component left empty by initialisation.
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 3 or Z.shape[2] != layout.dim:
        raise ValueError(f"Z must be (N, P, {layout.dim}), got {Z.shape}")
    n, p, d = Z.shape
    bad = np.flatnonzero(~np.isfinite(Z).all(axis=(1, 2)))
    if len(bad):
        raise ValueError(f"Z has non-finite values at sample {bad[0]} ({len(bad)} samples in all)")
    if not 1 <= n_components <= n:
        raise ValueError(f"need 1 <= n_components <= N={n}, got {n_components}")
    lengths = [n] if lengths is None else [int(t) for t in lengths]
    if sum(lengths) != n or min(lengths) < 1:
        raise ValueError(f"lengths {lengths} do not add up to N={n}")
    if n_init < 1 or (n_init > 1 and init == "kbins"):
        raise ValueError(f"n_init must be 1, or more with a k-means init; got {n_init} "
                         f"with {init!r}")
    Z = np.stack([align_hemisphere(Z[:, f], layout) for f in range(p)], axis=1)
    rng = np.random.default_rng(seed)
    reg = np.broadcast_to(np.asarray(reg_covar, dtype=float), (d,))
    data = CentredData(Z, layout)
    fits = [_em(data, _initial_responsibilities(Z, n_components, lengths, init, rng), reg, tol,
                max_iter) for _ in range(n_init)]
    return max(fits, key=lambda f: f.trace.objective[-1])


def _em(data: CentredData, resp: np.ndarray, reg: np.ndarray, tol: float, max_iter: int
        ) -> TPGMMFit:
    """EM from initial responsibilities ``resp`` (N, K); see :func:`fit_tpgmm`."""
    n, k = resp.shape
    p, d = data.centre.shape
    means = np.zeros((k, p, d))
    diff = np.broadcast_to(data.z, (k, *data.z.shape))  # hemisphere-aligned z - 0
    weights, means, covs = data.m_step(resp, diff, reg, means)
    objective, data_ll = [], []
    converged = False
    for it in range(max_iter + 1):
        lc, inv_l = G.cholesky_with_inverse(covs)
        log_lik, diff = data.e_step(means, lc, inv_l)
        log_resp, log_ev = G.log_responsibilities(log_lik, safe_log(weights))
        ll = float(log_ev.sum())
        data_ll.append(ll)
        objective.append(ll + covariance_log_prior(lc, inv_l, reg))
        if it > 0:
            gain = objective[-1] - objective[-2]
            # EM never loses more than rounding; a real drop is a defect, not convergence
            assert gain > -1e-9 * abs(objective[-2]) - 1e-9, f"EM objective fell by {-gain} nats"
            if gain < tol * n:
                converged = True
                break
        if it == max_iter:
            break
        weights, means, covs = data.m_step(np.exp(log_resp), diff, reg, means)
    model = TPGMM(weights, data.uncentre(means), covs, data.layout)
    trace = EMTrace(np.array(objective), np.array(data_ll), converged)
    return TPGMMFit(model, trace, np.exp(log_resp))


class CentredData:
    """The fixed data of an EM fit, arranged for its two steps.

    Each frame's plain coordinates are centred on their mean (the model is translation-
    equivariant; quaternions, bounded and sign-folded, are left as they are) and kept
    frame-major, ``(P, N, D)``, so both steps are batched matrix products over ``(K, P)``.
    Quadratic forms are computed from deviations ``z - mu_k``, never expanded into
    ``z z^T - mu mu^T``, which would cancel catastrophically for tight components far from the
    data mean.
    """

    def __init__(self, Z: np.ndarray, layout: Layout) -> None:
        centre = Z.mean(axis=0)                                              # (P, D)
        for qs in layout.quaternion_slices:
            centre[:, qs] = 0.0
        self.centre = centre
        self.z = np.ascontiguousarray((Z - centre).transpose(1, 0, 2))       # (P, N, D)
        self.layout = layout
        self.quaternion_slices = layout.quaternion_slices
        self._buffer: np.ndarray | None = None  # the deviations, reused by every E-step

    def uncentre(self, means: np.ndarray) -> np.ndarray:
        return means + self.centre

    def e_step(self, means: np.ndarray, cov_chol: np.ndarray, inv_l: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(N, K)`` log-likelihoods summed over frames, and the deviations they used.

        ``cov_chol`` (K, P, D, D) are the lower Cholesky factors ``L`` of the covariances and
        ``inv_l`` their inverses; ``|L^-1 (z - mu)|^2`` is the Mahalanobis distance. The
        deviations ``(K, P, N, D)`` are ``z - mu`` with each quaternion on its better sign, in
        a buffer the next E-step overwrites.
        """
        p, d = self.centre.shape
        if self._buffer is None or self._buffer.shape[0] != len(means):
            self._buffer = np.empty((len(means), *self.z.shape))
        diff, y = G.folded_deviations(self.z, means[:, :, None, :], np.swapaxes(inv_l, -1, -2),
                                      self.quaternion_slices, out=self._buffer)
        maha = np.einsum("kpnd,kpnd->nk", y, y)
        return -G.half_log_det(cov_chol).sum(-1) - 0.5 * (p * d * G.LOG_2PI + maha), diff

    @staticmethod
    def m_step(resp: np.ndarray, diff: np.ndarray, reg: np.ndarray, old_means: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MAP update of weights (K,), centred means (K, P, D) and covariances (K, P, D, D).

        ``diff`` (K, P, N, D) are the E-step's signed deviations from ``old_means`` (overwritten
        if writeable); the new mean moves by their responsibility-weighted average. A component
        without responsibility keeps its old mean.
        """
        nk = resp.sum(axis=0)
        weights = nk / nk.sum()
        alive = nk > 1e-10 * len(resp)
        rt = np.ascontiguousarray(resp.T)                                    # (K, N)
        shift = (rt[:, None, None, :] @ diff)[:, :, 0] / np.where(alive, nk, 1.0)[:, None, None]
        shift[~alive] = 0.0
        weighted = np.subtract(diff, shift[:, :, None, :], out=diff if diff.flags.writeable else None)
        weighted *= np.sqrt(rt)[:, None, :, None]
        scatter = np.swapaxes(weighted, -1, -2) @ weighted
        covs = G.regularize(G.symmetrize(scatter), reg) / (nk + 1.0)[:, None, None, None]
        return weights, old_means + shift, covs


def covariance_log_prior(cov_chol: np.ndarray, inv_l: np.ndarray, reg: np.ndarray) -> float:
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
    elif init in ("kmeans", "kmeans++"):
        labels = _kmeans_labels(Z.reshape(n, -1), k, init, rng)
    else:
        raise ValueError(f"init must be 'kbins', 'kmeans' or 'kmeans++', got {init!r}")
    resp = np.zeros((n, k))
    resp[np.arange(n), labels] = 1.0
    for empty in np.flatnonzero(resp.sum(axis=0) == 0):  # more components than distinct data
        resp[rng.integers(n)] = np.eye(k)[empty]
    return resp


def _kmeans_labels(flat: np.ndarray, k: int, init: Init, rng: np.random.Generator) -> np.ndarray:
    """``(N,)`` k-means labels of ``flat`` (N, P D), each coordinate scaled to unit variance."""
    scale = flat.std(axis=0)
    flat = flat / np.where(scale > 0, scale, 1.0)
    if init == "kmeans++":
        labels = kmeans(flat, k, rng).labels
        if len(np.unique(labels)) == k:
            return labels
    else:
        for _ in range(10):  # k-means++ can leave a cluster empty on unlucky seeds
            try:
                return kmeans2(flat, k, minit="++", seed=rng, missing="raise")[1]
            except ClusterError:
                continue
    raise ValueError(f"k-means found fewer than {k} clusters; use fewer components")
