"""A Gaussian mixture over a state vector, in the world frame.

This is what a TP-GMM becomes once its task parameters are instantiated
(:meth:`skillcell.models.tpgmm.TPGMM.in_frames`). Quaternion blocks of the state (see
:class:`~skillcell.models.frames.Layout`) are handled sign-invariantly: a sample is evaluated
with each quaternion on the hemisphere of the component's mean, so ``q`` and ``-q`` score alike.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from skillcell.models import gaussians as G
from skillcell.models.frames import Layout
from skillcell.models.gaussians import logsumexp


class GMM:
    """``K`` weighted Gaussians over ``D`` dimensions.

    Give either ``covariances`` (K, D, D) or ``precisions`` (K, D, D); the other is derived on
    first use. ``weights`` (K,) are normalised (kept as given if they sum to one); ``means`` is
    (K, D).
    """

    def __init__(self, weights: np.ndarray, means: np.ndarray, *,
                 covariances: np.ndarray | None = None, precisions: np.ndarray | None = None,
                 layout: Layout | None = None) -> None:
        self.means = np.asarray(means, dtype=float)
        k, d = self.means.shape
        w = np.asarray(weights, dtype=float)
        if w.shape != (k,) or np.any(w < 0) or not np.isfinite(w).all() or w.sum() <= 0:
            raise ValueError(f"weights must be {k} non-negative numbers with a positive sum")
        self.weights = w if abs(w.sum() - 1.0) < 1e-12 else w / w.sum()  # keep stored bits
        if (covariances is None) == (precisions is None):
            raise ValueError("give exactly one of covariances and precisions")
        if covariances is not None:
            covariances = np.asarray(covariances, dtype=float)
            if covariances.shape != (k, d, d):
                raise ValueError(f"covariances must be {(k, d, d)}, got {covariances.shape}")
            G.check_covariances(covariances)
            self.__dict__["covariances"] = covariances
        else:
            precisions = np.asarray(precisions, dtype=float)
            if precisions.shape != (k, d, d):
                raise ValueError(f"precisions must be {(k, d, d)}, got {precisions.shape}")
            G.check_covariances(precisions, "precisions")
            self.__dict__["precisions"] = precisions
        self.layout = Layout.euclidean(d) if layout is None else layout
        if self.layout.dim != d:
            raise ValueError(f"layout of dimension {self.layout.dim} for a GMM of dimension {d}")

    @classmethod
    def unchecked(cls, weights: np.ndarray, log_weights: np.ndarray, means: np.ndarray,
                  precisions: np.ndarray, precision_cholesky: np.ndarray, layout: Layout) -> GMM:
        """A GMM from parts its caller guarantees valid (the TP-GMM product, a hot path)."""
        gmm = object.__new__(cls)
        gmm.weights, gmm.means, gmm.layout = weights, means, layout
        gmm.__dict__.update(precisions=precisions, log_weights=log_weights,
                            precision_cholesky=precision_cholesky)
        return gmm

    @property
    def n_components(self) -> int:
        return self.means.shape[0]

    @property
    def dim(self) -> int:
        return self.means.shape[1]

    @cached_property
    def covariances(self) -> np.ndarray:
        return G.symmetrize(np.linalg.inv(self.precisions))

    @cached_property
    def precisions(self) -> np.ndarray:
        f = self.precision_cholesky
        return f @ np.swapaxes(f, -1, -2)

    @cached_property
    def precision_cholesky(self) -> np.ndarray:
        """``(K, D, D)`` triangular ``F`` with ``precision = F @ F.T``."""
        if "covariances" in self.__dict__:
            return G.precision_cholesky(self.covariances)
        return G.safe_cholesky(self.precisions)

    @cached_property
    def log_weights(self) -> np.ndarray:
        return G.safe_log(self.weights)

    @cached_property
    def _half_logdet_precision(self) -> np.ndarray:
        return G.half_log_det(self.precision_cholesky)

    def component_log_pdf(self, x: np.ndarray) -> np.ndarray:
        """``(N, K)`` log-density of each sample under each component (weights not included).

        Quaternion blocks count with their better sign (see ``gaussians.folded_deviations``).
        """
        return G.log_pdf_precision(np.atleast_2d(x), self.means, self.precision_cholesky,
                                   self.layout.quaternion_slices, self.precisions,
                                   self._half_logdet_precision)

    def mahalanobis2(self, x: np.ndarray) -> np.ndarray:
        """``(N, K)`` squared Mahalanobis distance of each sample to each component's mean,
        quaternion blocks with their better sign."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        _, y = G.folded_deviations(x[None], self.means[:, None, :], self.precision_cholesky,
                                   self.layout.quaternion_slices, self.precisions)
        return np.sum(y * y, axis=-1).T

    def log_pdf(self, x: np.ndarray) -> np.ndarray:
        """``(N,)`` log-density of samples ``x`` (N, D) under the mixture."""
        return logsumexp(self.component_log_pdf(x) + self.log_weights, axis=1)

    def log_responsibilities(self, x: np.ndarray) -> np.ndarray:
        """``(N, K)`` log-posterior of each component given each sample."""
        return G.log_responsibilities(self.component_log_pdf(x), self.log_weights)[0]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, D)`` samples; the generator carries the seed."""
        ks = rng.choice(self.n_components, size=n, p=self.weights)
        lc = G.safe_cholesky(self.covariances)
        eps = rng.standard_normal((n, self.dim))
        return self.means[ks] + np.einsum("nde,ne->nd", lc[ks], eps)

    def marginal(self, dims: np.ndarray | list[int]) -> GMM:
        """The mixture over a subset of dimensions, as plain coordinates (no pose layout)."""
        dims = np.asarray(dims)
        return GMM(self.weights, self.means[:, dims],
                   covariances=self.covariances[:, dims[:, None], dims])
