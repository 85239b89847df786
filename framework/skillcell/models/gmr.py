"""Gaussian mixture regression: condition a GMM on some dimensions, predict the others.

For inputs ``x_I`` the conditional of a joint GMM over ``[x_I, x_O]`` is again a GMM, with
weights ``p(k | x_I)`` (computed in the log domain), means
``mu_O + S_OI S_II^-1 (x_I - mu_I)`` and covariances ``S_OO - S_OI S_II^-1 S_IO``. The
regression output is that mixture's mean and covariance (moment matching). Inputs and outputs
are plain coordinates (time, phase, positions); quaternion outputs need normalising afterwards.
"""

from __future__ import annotations

import numpy as np

from skillcell.models import gaussians as G
from skillcell.models.gmm import GMM


def _conditional_parts(gmm: GMM, in_dims: np.ndarray, out_dims: np.ndarray, x_in: np.ndarray):
    """Per sample and component: log-weights ``(N, K)``, means ``(N, K, O)``, covariances ``(K, O, O)``."""
    S = gmm.covariances
    s_ii = S[:, in_dims[:, None], in_dims]
    s_oi = S[:, out_dims[:, None], in_dims]
    s_oo = S[:, out_dims[:, None], out_dims]
    gain = np.swapaxes(np.linalg.solve(s_ii, np.swapaxes(s_oi, -1, -2)), -1, -2)  # S_OI S_II^-1
    mu_i, mu_o = gmm.means[:, in_dims], gmm.means[:, out_dims]
    marginal = G.log_pdf(x_in, mu_i, s_ii)                                      # (N, K)
    log_w = G.log_responsibilities(marginal, gmm.log_weights)[0]
    means = mu_o[None] + np.einsum("koi,nki->nko", gain, x_in[:, None, :] - mu_i[None])
    covs = G.symmetrize(s_oo - gain @ np.swapaxes(s_oi, -1, -2))
    return log_w, means, covs


def condition(gmm: GMM, x_in: np.ndarray, in_dims: list[int], out_dims: list[int]) -> GMM:
    """The conditional GMM over ``out_dims`` given the values ``x_in`` (I,) of ``in_dims``."""
    x_in = np.asarray(x_in, dtype=float)[None]
    log_w, means, covs = _conditional_parts(gmm, np.asarray(in_dims), np.asarray(out_dims), x_in)
    return GMM(np.exp(log_w[0]), means[0], covariances=covs)


def regress(gmm: GMM, x_in: np.ndarray, in_dims: list[int], out_dims: list[int]
            ) -> tuple[np.ndarray, np.ndarray]:
    """GMR for inputs ``x_in`` (N, I): predicted means ``(N, O)`` and covariances ``(N, O, O)``."""
    x_in = np.atleast_2d(np.asarray(x_in, dtype=float))
    log_w, means, covs = _conditional_parts(gmm, np.asarray(in_dims), np.asarray(out_dims), x_in)
    w = np.exp(log_w)                                                           # (N, K)
    mean = np.einsum("nk,nko->no", w, means)
    dev = means - mean[:, None]
    cov = np.einsum("nk,koq->noq", w, covs) + np.einsum("nk,nko,nkq->noq", w, dev, dev)
    return mean, G.symmetrize(cov)
