"""Trajectory retrieval: a finite-horizon linear-quadratic tracker (LQT) of a sequence of Gaussians.

The tracked system is a double integrator on every coordinate of a tangent-space state ``y``:
``y_{t+1} = y_t + dt v_t + dt^2/2 u_t``, ``v_{t+1} = v_t + dt u_t``, with accelerations ``u``
as controls. The cost is ``sum_t (y_t - mu_t)^T Q_t (y_t - mu_t) + sum_t u_t^T R u_t`` with
``Q_t`` the precision of the ``t``-th Gaussian, so the retrieved trajectory passes close to a
mean where its Gaussian is tight and loosely where it is wide.

Orientation is tracked in a tangent space, not in raw quaternion coordinates: each pose block's
quaternion ``q`` is mapped to the rotation vector ``r = log(q_ref^-1 * q)`` about the start
orientation ``q_ref``, and each Gaussian's covariance is carried over by the Jacobian of that
map (Pinocchio's ``Jlog3``). Along the sequence of targets, each rotation vector is taken on
the branch ``r + 2 pi k r/|r|`` (k integer) nearest the previous target's, so a turn that
passes the far side of the start orientation goes the short way instead of unwinding. The
result is mapped back with ``q = q_ref * exp(r)``, which is continuous along the trajectory
and starts with the sign of ``x0``'s quaternion. Other coordinates are tracked as they are.

:func:`lqt_batch` solves the least-squares problem over the whole control sequence at once;
:func:`lqt_recursive` runs the backward Riccati recursion and rolls the feedback law forward.
Both return the same trajectory; the recursive form also returns the feedback gains.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from skillcell.models import gaussians as G
from skillcell.models.frames import Layout, quaternion_left_matrix
from skillcell.models.gmm import GMM
from skillcell.models.hsmm import Segment


@dataclass(frozen=True)
class TangentSpace:
    """The chart ``x (D,) -> y (D - P_blocks,)`` that replaces each quaternion by a rotation vector.

    ``q_refs`` (B, 4) are the reference orientations of the ``B`` pose blocks of ``layout``.
    """

    layout: Layout
    q_refs: np.ndarray

    @classmethod
    def at(cls, x_ref: np.ndarray, layout: Layout) -> TangentSpace:
        """The chart centred on the orientations of state ``x_ref`` (D,)."""
        q = np.array([x_ref[qs] / np.linalg.norm(x_ref[qs]) for qs in layout.quaternion_slices])
        return cls(layout, q.reshape(-1, 4))

    @property
    def dim(self) -> int:
        return self.layout.dim - len(self.layout.pose_starts)

    @cached_property
    def _pieces(self) -> tuple[tuple[str, slice, slice], ...]:
        """Pieces of x and y: ('plain', xs, ys) or ('quat', xs, ys), in order."""
        pieces, xi, yi = [], 0, 0
        for qs in self.layout.quaternion_slices:
            if qs.start > xi:
                n = qs.start - xi
                pieces.append(("plain", slice(xi, xi + n), slice(yi, yi + n)))
                yi += n
            pieces.append(("quat", qs, slice(yi, yi + 3)))
            xi, yi = qs.stop, yi + 3
        if xi < self.layout.dim:
            n = self.layout.dim - xi
            pieces.append(("plain", slice(xi, xi + n), slice(yi, yi + n)))
        return tuple(pieces)

    def to_tangent(self, x: np.ndarray) -> np.ndarray:
        """``(N, D)`` states to ``(N, D')`` tangent coordinates."""
        x = np.atleast_2d(x)
        y = np.empty((len(x), self.dim))
        b = 0
        for kind, xs, ys in self._pieces:
            if kind == "plain":
                y[:, ys] = x[:, xs]
            else:
                ref = Rotation.from_quat(self.q_refs[b])
                y[:, ys] = (ref.inv() * Rotation.from_quat(x[:, xs])).as_rotvec()
                b += 1
        return y

    def from_tangent(self, y: np.ndarray) -> np.ndarray:
        """``(N, D')`` tangent coordinates to ``(N, D)`` states.

        Quaternions are ``q_ref * exp(r)``: continuous in ``r``, with the sign of ``q_ref``.
        """
        y = np.atleast_2d(y)
        x = np.empty((len(y), self.layout.dim))
        b = 0
        for kind, xs, ys in self._pieces:
            if kind == "plain":
                x[:, xs] = y[:, ys]
            else:
                exp_r = Rotation.from_rotvec(y[:, ys]).as_quat()
                x[:, xs] = exp_r @ quaternion_left_matrix(self.q_refs[b]).T
                b += 1
        return x

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``(N, D', D)`` derivative of the chart at states ``x`` (N, D) w.r.t. raw coordinates.

        For a quaternion block: ``dr/dq = Jlog3(R(p)) @ 2 E(p) @ Q(q_ref^-1) / |q|`` with
        ``p = q_ref^-1 * q / |q|`` and ``E(p) dp = vec(p^-1 * dp)``; it annihilates ``q`` itself,
        so the near-degenerate variance along a unit quaternion's norm does not leak in.
        """
        x = np.atleast_2d(x)
        H = np.zeros((len(x), self.dim, self.layout.dim))
        conj = np.array([-1.0, -1.0, -1.0, 1.0])
        b = 0
        for kind, xs, ys in self._pieces:
            if kind == "plain":
                H[:, ys, xs] = np.eye(xs.stop - xs.start)
            else:
                norm = np.linalg.norm(x[:, xs], axis=1, keepdims=True)
                q = x[:, xs] / norm
                Qr = quaternion_left_matrix(self.q_refs[b] * conj)           # (4, 4)
                p = q @ Qr.T                                                  # (N, 4)
                E = quaternion_left_matrix(p * conj)[:, :3]                   # (N, 3, 4)
                jlog = np.array([pin.Jlog3(R) for R in Rotation.from_quat(p).as_matrix()])
                H[:, ys, xs] = jlog @ (2.0 * E) @ Qr / norm[:, :, None]
                b += 1
        return H

    def gaussians(self, means: np.ndarray, covariances: np.ndarray,
                  extra_turns: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A sequence of Gaussians ``(T, D)``, ``(T, D, D)`` as tangent means ``(T, D')`` and precisions.

        Each quaternion mean is first put on the hemisphere of its reference, then its rotation
        vector on the branch nearest the previous step's (the start, ``r = 0``, for the first),
        then ``extra_turns`` (T,) full turns further about its own axis, if given: -1 on the
        last targets of a turn asks for it the long way round.
        """
        means = np.array(means, dtype=float)
        for b, qs in enumerate(self.layout.quaternion_slices):
            flip = means[:, qs] @ self.q_refs[b] < 0
            if flip.any():
                means[flip] *= self.layout.quaternion_flip(b)
                covariances = np.array(covariances, dtype=float)
                covariances[flip] *= self.layout.quaternion_flip_outer(b)
        H = self.jacobian(means)
        mu_y = self.to_tangent(means)
        for kind, _, ys in self._pieces:
            if kind == "quat":
                _unwrap(mu_y[:, ys], H[:, ys])
                if extra_turns is not None:
                    for t in np.flatnonzero(extra_turns):
                        r, J = _on_branch(mu_y[t, ys], H[t, ys], int(extra_turns[t]))
                        mu_y[t, ys], H[t, ys] = r, J
        cov_y = G.symmetrize(H @ covariances @ np.swapaxes(H, -1, -2))
        f = G.precision_cholesky(cov_y)
        return mu_y, f @ np.swapaxes(f, -1, -2)


def _unwrap(r: np.ndarray, J: np.ndarray) -> None:
    """Put rotation vectors ``r`` (T, 3) on the branches nearest each predecessor, in place.

    ``r + 2 pi k r/|r|`` is the same rotation for any integer ``k``; each step takes the ``k``
    closest to the previous vector (0 before the first), so turns of several revolutions stay
    continuous. ``J`` (T, 3, D) are the Jacobians of ``r``, updated by the branch map's
    derivative ``I + 2 pi k (I - u u^T) / |r|``. A target at the start orientation itself after
    a full turn (``|r| = 0`` on a branch ``k != 0``) sits on the chart's singularity and is
    refused.
    """
    prev = np.zeros(3)
    for t in range(len(r)):
        norm = np.linalg.norm(r[t])
        if norm > 1e-9:
            k = int(np.round((prev @ (r[t] / norm) - norm) / (2.0 * np.pi)))
            if k:
                r[t], J[t] = _on_branch(r[t], J[t], k)
        elif np.linalg.norm(prev) > np.pi:
            raise ValueError(f"orientation target {t} is the start orientation after a full turn: "
                             "the tangent chart at the start cannot represent it")
        prev = r[t]


def _on_branch(r: np.ndarray, J: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The rotation vector ``r`` (3,) ``k`` full turns further about its axis, ``r + 2 pi k r/|r|``,
    and its Jacobian ``J`` (3, D) carried by the branch map's derivative
    ``I + 2 pi k (I - u u^T) / |r|``."""
    norm = np.linalg.norm(r)
    if norm < 1e-9:
        raise ValueError("a target at the start orientation has no axis to turn about")
    u = r / norm
    eye = np.eye(3)
    return r + 2.0 * np.pi * k * u, (eye + 2.0 * np.pi * k * (eye - np.outer(u, u)) / norm) @ J


def stepwise_targets(gmm: GMM, segments: list[Segment]) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian of the active component at each step: means ``(T, D)``, covariances ``(T, D, D)``."""
    ks = np.concatenate([np.full(s.duration, s.component) for s in segments])
    return gmm.means[ks], gmm.covariances[ks]


def double_integrator(dim: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete ``(A (2n, 2n), B (2n, n))`` of ``n`` double integrators, state ``[y, v]``."""
    i = np.eye(dim)
    A = np.block([[i, dt * i], [np.zeros((dim, dim)), i]])
    B = np.vstack([0.5 * dt * dt * i, dt * i])
    return A, B


@dataclass(frozen=True)
class LQTResult:
    """A retrieved trajectory of ``T`` steps.

    x : ``(T, D)`` states (world frame; unit quaternions, continuous, with ``x0``'s sign).
    y, v : ``(T, D')`` tangent coordinates and their velocities (per second).
    u : ``(T - 1, D')`` accelerations (per second squared).
    gains : ``(T - 1, D', 2 D')`` feedback gains ``u_t = -K_t [y_t, v_t] + k_t`` (recursive form only).
    """

    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    u: np.ndarray
    gains: np.ndarray | None = None


def _setup(x0, means, covariances, layout, dt, v0, extra_turns=None):
    x0 = np.asarray(x0, dtype=float)
    means = np.asarray(means, dtype=float)
    d = layout.dim
    if x0.shape != (d,) or means.ndim != 2 or means.shape[1] != d \
            or np.shape(covariances) != (len(means), d, d):
        raise ValueError(f"need x0 ({d},), means (T, {d}) and covariances (T, {d}, {d}); got "
                         f"{x0.shape}, {means.shape} and {np.shape(covariances)}")
    if len(means) < 2:
        raise ValueError("an LQT needs at least two steps")
    if not dt > 0:
        raise ValueError(f"the time step must be positive, got {dt}")
    chart = TangentSpace.at(x0, layout)
    if v0 is not None and np.shape(v0) != (chart.dim,):
        raise ValueError(f"v0 must be a tangent velocity of shape ({chart.dim},), got {np.shape(v0)}")
    if extra_turns is not None and np.shape(extra_turns) != (len(means),):
        raise ValueError(f"extra_turns must have one entry per target, shape ({len(means)},)")
    mu_y, q_y = chart.gaussians(means, covariances, extra_turns)
    n = chart.dim
    s0 = np.concatenate([chart.to_tangent(x0)[0], np.zeros(n) if v0 is None else v0])
    return chart, mu_y, q_y, n, s0


def _result(chart: TangentSpace, states: np.ndarray, u: np.ndarray, gains=None) -> LQTResult:
    n = chart.dim
    return LQTResult(chart.from_tangent(states[:, :n]), states[:, :n], states[:, n:], u, gains)


def lqt_batch(x0: np.ndarray, means: np.ndarray, covariances: np.ndarray, layout: Layout, *,
              dt: float, control_cost: float = 10.0, v0: np.ndarray | None = None) -> LQTResult:
    """Track ``T`` Gaussians ``(T, D)``, ``(T, D, D)`` from state ``x0`` (D,), all at once.

    ``dt`` is the step in seconds; ``control_cost`` weighs squared accelerations (``R = c I``,
    per (m/s^2)^2 or (rad/s^2)^2) against the precision-weighted squared tracking errors. The
    default 10 gives demonstration-like speeds for components of mm-to-cm spread at ``dt`` 0.1 s
    (1e-4 tracks each mean within a step, at several m/s);
    ``v0`` (D',) is the initial tangent velocity, zero by default. This form builds dense
    ``(2 D' T)^2`` matrices (about 1.4 MB at T = 60, 560 MB at T = 600): it is the reference
    for :func:`lqt_recursive`, which scales linearly in ``T``.
    """
    chart, mu_y, q_y, n, s0 = _setup(x0, means, covariances, layout, dt, v0)
    T = len(means)
    A, B = double_integrator(n, dt)
    # states s_t = A^t s0 + sum_{j<t} A^(t-1-j) B u_j, for t = 0..T-1
    powers = [np.eye(2 * n)]
    for _ in range(T - 1):
        powers.append(A @ powers[-1])
    Sx = np.vstack(powers)                                          # (T 2n, 2n)
    blocks = np.array(powers[:-1]) @ B                              # A^m B, m = 0..T-2
    t_idx, j_idx = np.tril_indices(T, -1, T - 1)                    # control j acts on state t > j
    Su = np.zeros((T, T - 1, 2 * n, n))
    Su[t_idx, j_idx] = blocks[t_idx - 1 - j_idx]
    Su = Su.transpose(0, 2, 1, 3).reshape(T * 2 * n, (T - 1) * n)
    Q = np.zeros((T * 2 * n, T * 2 * n))
    target = np.zeros(T * 2 * n)
    for t in range(T):
        Q[t * 2 * n:t * 2 * n + n, t * 2 * n:t * 2 * n + n] = q_y[t]
        target[t * 2 * n:t * 2 * n + n] = mu_y[t]
    SuQ = Su.T @ Q
    u = np.linalg.solve(SuQ @ Su + control_cost * np.eye((T - 1) * n), SuQ @ (target - Sx @ s0))
    states = (Sx @ s0 + Su @ u).reshape(T, 2 * n)
    return _result(chart, states, u.reshape(T - 1, n))


def lqt_recursive(x0: np.ndarray, means: np.ndarray, covariances: np.ndarray, layout: Layout, *,
                  dt: float, control_cost: float = 10.0, v0: np.ndarray | None = None,
                  extra_turns: np.ndarray | None = None) -> LQTResult:
    """Same problem as :func:`lqt_batch`, by backward Riccati recursion and forward roll-out;
    ``extra_turns`` as in :meth:`TangentSpace.gaussians`.

    The cost-to-go is ``s^T V_t s - 2 w_t^T s + const``; the control law
    ``u_t = -K_t s_t + k_t`` is returned as ``gains`` (K_t) so a controller can close the loop.
    """
    chart, mu_y, q_y, n, s0 = _setup(x0, means, covariances, layout, dt, v0, extra_turns)
    T = len(means)
    A, B = double_integrator(n, dt)
    R = control_cost * np.eye(n)

    def q_full(t):
        Qt = np.zeros((2 * n, 2 * n))
        Qt[:n, :n] = q_y[t]
        return Qt, Qt[:, :n] @ mu_y[t]

    V, w = q_full(T - 1)
    K = np.zeros((T - 1, n, 2 * n))
    k = np.zeros((T - 1, n))
    for t in range(T - 2, -1, -1):
        BV = B.T @ V
        M = R + BV @ B
        K[t] = np.linalg.solve(M, BV @ A)
        k[t] = np.linalg.solve(M, B.T @ w)
        Acl = A - B @ K[t]
        Qt, qt = q_full(t)
        V = G.symmetrize(Qt + A.T @ V @ Acl)
        w = qt + Acl.T @ w
    states = np.zeros((T, 2 * n))
    u = np.zeros((T - 1, n))
    states[0] = s0
    for t in range(T - 1):
        u[t] = -K[t] @ states[t] + k[t]
        states[t + 1] = A @ states[t] + B @ u[t]
    return _result(chart, states, u, K)
