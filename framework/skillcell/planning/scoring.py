"""A GTN's edges compiled into arrays for the online query (Alg. 2's inner loop).

Every component of every TP-GMM on the edges out of one node becomes a row of stacked arrays,
one stack for the free parameters and one for the judged entities, each padded to one shape
(dimension ``D``, number of frames ``P``). One decision is then two vectorised passes, whatever
the number of edges and modes:

1. the free parameters of every edge and mode (eq. 6): each parameter component's product
   Gaussian in the current and goal frames, its mean the parameter's frame;
2. every judged entity under every mode, in the frames of the state, the goal and the mode's free
   parameters: its *confidence*, the chi-square tail of its squared Mahalanobis distance in the
   frame that finds it least typical (eq. 9), and its *density* per dimension under the mode's
   weighted product Gaussian (eq. 7's pdf).

A mode's score and density are their harmonic means over the entities the edge judges (eq. 7).
The frames are made once per decision, and one Cholesky factor of each product precision gives
both its log-determinant and the density's quadratic form. See :mod:`skillcell.planning.gtn`
for what the TP-GMMs hold.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtrc

from skillcell.models.frames import (
    POSE_DIM,
    canonical_quaternion,
    normalize_quaternion,
    quaternion_left_matrix,
    rotation_matrix,
)
from skillcell.models.gaussians import LOG_2PI

FrameRef = tuple[str, str]    # ("robot", ""), ("now", object), ("goal", object) or ("free", parameter)
IDENTITY = np.array([0.0, 0, 0, 0, 0, 0, 1])   # stands in for a frame the state lacks
TINY = 1e-300   # a score or density below this is 0 (its reciprocal stays finite)
GATE = "(in place)"   # a gate's slot is named "<object> (in place)" (see gtn.py)
QUATERNION = slice(3, 7)   # the quaternion of a state whose layout is a pose first


@dataclass(frozen=True)
class _Rows:
    """The components of one pass (the free parameters, or the judged entities), padded to one
    shape: ``P`` frames (a frame a row lacks has zero precision: it neither pulls nor objects) and
    ``D`` dimensions (a smaller entity has unit precision there in its first frame, where its
    state and mean are 0). Their local Gaussians, the rows of the frame table they are seen
    from, and the output slot each feeds (a free parameter's value, or an entity under a mode)."""

    means: np.ndarray            # (R, P, D, 1)
    precisions: np.ndarray       # (R, P, D, D)
    sign_frames: tuple[np.ndarray, np.ndarray]   # (R,) rows, the frame whose q sign each keeps
    log_weights: np.ndarray      # (R,) each component's mixture weight
    frames: np.ndarray           # (R, P) rows of the frame table
    slots: np.ndarray            # (R,), in order
    fed: np.ndarray              # the distinct slots, in order
    starts: np.ndarray           # the row where each begins
    entities: np.ndarray         # (R,) the judged entity (index into CompiledEdges.entities)
    dims: np.ndarray             # (R,) the entity's own dimension


@dataclass(frozen=True)
class _Judged:
    """The judged entities' components, one row each, seen from their own frames only: each row's
    frames are pairs ``(row, frame)`` in row order, so that no work goes to a frame a row lacks.
    Dimensions are padded to ``D`` as in :class:`_Rows`, in the row's first pair."""

    means: np.ndarray            # (Q, D, 1) per pair, local
    precisions: np.ndarray       # (Q, D, D)
    frames: np.ndarray           # (Q,) rows of the frame table
    pair_rows: np.ndarray        # (Q,) the row of each pair
    row_starts: np.ndarray       # (R,) each row's first pair
    sign_pairs: np.ndarray       # (R,) the pair whose quaternion sign each row keeps
    log_weights: np.ndarray      # (R,)
    slots: np.ndarray            # (R,), in order
    fed: np.ndarray              # the distinct slots, in order
    starts: np.ndarray           # the row where each begins
    entities: np.ndarray         # (R,)
    dims: np.ndarray             # (R,)


@dataclass(frozen=True)
class Scored:
    """One decision's options as :meth:`CompiledEdges.score` finds them: which are valid (their
    frames all exist), and for every option its score and density, for every entity slot its
    confidence, for every free slot its frame (7,) and how much each of its frames pulls it: the
    frame's share of the precision's trace over the position and over the orientation."""

    valid: np.ndarray         # (O,) bool
    scores: np.ndarray        # (O,)
    densities: np.ndarray     # (O,)
    confidences: np.ndarray   # (S,)
    free: np.ndarray          # (F, 7)
    pulls: np.ndarray         # (F, P, 2)


class CompiledEdges:
    """The edges ``edges`` (:class:`~skillcell.planning.gtn.EdgeModel`) as stacked rows.

    ``options`` are their (edge, mode) pairs in order; each judges the edge's entities, one
    entity slot each (``slots_of_option``, named ``names_of_option``, numbered in turn), and has
    a free slot per free parameter (``free_of_option``). The frame table of a decision holds the
    frames of ``refs`` (the robot base, objects now and in the goal) and then one per free slot.
    Every TP-GMM's layout is a pose first (``Layout.pose_and``)."""

    def __init__(self, edges: Sequence) -> None:
        self.edges = list(edges)
        specs = [[*e.params.values(), *e.entities.values(), *e.gates.values()] for e in self.edges]
        assert all(t.model.layout.pose_starts == (0,) for ts in specs for t in ts)
        self.needs = [{r for t in ts for r in t.frames if r[0] != "free"} for ts in specs]
        self.refs: list[FrameRef] = sorted(set().union(*self.needs))
        at = {r: i for i, r in enumerate(self.refs)}
        self.options = [(i, m) for i, e in enumerate(self.edges) for m in range(len(e.modes))]
        self.option_edge = np.array([i for i, _ in self.options], dtype=int)
        self.index = {(self.edges[i].source, self.edges[i].target, m): o
                      for o, (i, m) in enumerate(self.options)}
        free_at, entity_at = {}, {}
        self.free_of_option: list[dict[str, int]] = []
        self.slots_of_option: list[list[int]] = []
        self.names_of_option: list[list[str]] = []
        for i, m in self.options:
            e = self.edges[i]
            names = [*e.entities, *gate_names(e)]
            self.free_of_option.append({name: free_at.setdefault((i, name, m), len(free_at))
                                        for name in e.params})
            self.slots_of_option.append([entity_at.setdefault((i, entity, m), len(entity_at))
                                         for entity in names])
            self.names_of_option.append(names)
        # every option judges at least one entity, its slots numbered in turn, gates last
        self.first_slot = np.array([slots[0] for slots in self.slots_of_option], dtype=int)
        dense = np.ones(len(entity_at), bool)   # the slots the density counts: not gates
        for (i, entity, _), slot in entity_at.items():
            dense[slot] = entity not in gate_names(self.edges[i])
        self._counted = np.array([np.ones_like(dense), dense])                  # (2, S)
        self._n_counted = (np.add.reduceat(self._counted.astype(float), self.first_slot, axis=1)
                           if self.options else np.zeros((2, 0)))
        self.n_free = len(free_at)
        self.dim = max((t.model.dim for ts in specs for t in ts), default=POSE_DIM)
        self.entities: list[str] = []
        params, entities = self._rows(at, free_at, entity_at)
        self.param_rows = _stack(params, self.dim) if params else None
        self.entity_rows = _stack_pairs(entities, self.dim) if entities else None
        self.slot_dims = np.ones(len(entity_at), dtype=int)
        if entities:
            self.slot_dims[self.entity_rows.slots] = self.entity_rows.dims
        self._quaternion = np.zeros(self.dim, bool)
        self._quaternion[QUATERNION] = True
        self._table = _frame_table(len(self.refs) + self.n_free, self.dim)
        self._signs = np.ones((2, self.dim))                                     # q and -q
        self._signs[1, QUATERNION] = -1.0

    def _rows(self, at: Mapping[FrameRef, int], free_at: Mapping[tuple, int],
              entity_at: Mapping[tuple, int]) -> tuple[list, list]:
        """Every component of the free parameters' and of the judged entities' TP-GMMs as a row
        ``(tpgmm, component, frames, slot, entity)``: the rows of the frame table it is seen
        from (``at`` the decision's frames, then the free slots), the slot it feeds, and the
        index of the entity it judges in :attr:`entities` (which it fills)."""
        params, entities = [], []
        for i, e in enumerate(self.edges):
            for name, t in e.params.items():
                for c in range(len(e.modes)):   # component m is mode m's
                    params.append((t, c, [at[r] for r in t.frames], free_at[(i, name, c)], 0))
            for entity, t in [*e.entities.items(), *zip(gate_names(e), e.gates.values(), strict=True)]:
                if entity not in self.entities:
                    self.entities.append(entity)
                for c, m in enumerate(t.modes):
                    frames = [len(at) + free_at[(i, r[1], m)] if r[0] == "free" else at[r]
                              for r in t.frames]
                    entities.append((t, c, frames, entity_at[(i, entity, m)],
                                     self.entities.index(entity)))
        return params, entities

    def score(self, refs: Mapping[FrameRef, np.ndarray],
              entity_states: Callable[[str], np.ndarray]) -> Scored:
        """Every option scored. ``refs`` gives the poses (7,) of the decision's frames (an option
        that needs one it lacks is not valid), ``entity_states(entity)`` the judged entity's
        state in each of its symmetric variants (V, D)."""
        valid = np.array([needs <= refs.keys() for needs in self.needs], bool)[self.option_edge]
        if not self.options:
            return Scored(valid, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 7)),
                          np.zeros((0, 0, 2)))
        poses = np.array([refs.get(r, IDENTITY) for r in self.refs], float).reshape(-1, 7)
        A, b = self._table[0].copy(), self._table[1].copy()                    # (N, D, D), (N, D)
        _put_frames(A, b, 0, poses)
        free = IDENTITY * np.ones((self.n_free, 1))
        pulls = np.zeros((self.n_free, 0, 2))
        if self.param_rows is not None:   # eq. (6): the frames of the free parameters
            mu, lam = self._in_world(self.param_rows, A, b)
            prec, eta = self._product(mu, lam)
            free[self.param_rows.slots] = _canonical(np.linalg.solve(prec, eta)[:, :7, 0])
            pulls = np.zeros((self.n_free, mu.shape[1], 2))
            pulls[self.param_rows.slots] = _shares(lam)
            _put_frames(A, b, len(poses), free)
        g = self.entity_rows
        x = self._states(entity_states)[g.entities]                              # (R, V, D)
        mu, lam = self._pairs_in_world(g, A, b)
        d2 = np.full(len(self.slot_dims), np.inf)
        d2[g.fed] = np.minimum.reduceat(self._worst_frame_distance(x, mu, lam), g.starts)
        log_density = np.full(len(self.slot_dims), -np.inf)
        prec = np.add.reduceat(lam, g.row_starts, axis=0)
        eta = np.add.reduceat(lam @ mu[..., None], g.row_starts, axis=0)
        log_pdf = self._log_pdf(x, prec, eta)
        log_density[g.fed] = np.maximum.reduceat(log_pdf, g.starts)
        confidence = chdtrc(self.slot_dims, d2)
        scores, densities = self._harmonic_means(np.array([confidence,
                                                           np.exp(log_density / self.slot_dims)]))
        return Scored(valid, scores, densities, confidence, free, pulls)

    def _states(self, entity_states: Callable[[str], np.ndarray]) -> np.ndarray:
        """Every judged entity's variants (E, V, D), a smaller entity's padded with 0 and a
        smaller set of variants with its last (which neither the nearest nor the farthest is
        changed by)."""
        states = [entity_states(e) for e in self.entities]
        n = max(len(v) for v in states)
        out = np.zeros((len(states), n, self.dim))
        for i, v in enumerate(states):
            out[i, :, :v.shape[1]] = v[np.minimum(np.arange(n), len(v) - 1)]
        return out

    def _in_world(self, g: _Rows, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rows' local Gaussians in the world, seen from the frames ``A`` (N, D, D), ``b``
        (N, D) of the table: means (R, P, D), precisions (R, P, D, D) (``A^-T = A``), each
        quaternion on the side of its row's sign frame (so the product does not mix q and -q)."""
        A, b = A[g.frames], b[g.frames]
        mu = (A @ g.means)[..., 0] + b
        lam = A @ g.precisions @ np.swapaxes(A, -1, -2).copy()   # contiguous: matmul's fast path
        rows, frames = g.sign_frames
        reference = mu[rows, frames, QUATERNION]                                 # (R, 4)
        flip = (mu[..., QUATERNION] * reference[:, None]).sum(axis=2) < 0           # (R, P)
        if flip.any():
            s = np.where(flip[..., None] & self._quaternion, -1.0, 1.0)          # (R, P, D)
            mu, lam = mu * s, lam * s[..., :, None] * s[..., None, :]
        return mu, lam

    @staticmethod
    def _product(mu: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The product Gaussians of the rows' frames in information form: precisions (R, D, D)
        and information vectors (R, D, 1)."""
        return lam.sum(axis=1), (lam @ mu[..., None]).sum(axis=1)

    def _pairs_in_world(self, g: _Judged, A: np.ndarray, b: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`_in_world`, per pair: means (Q, D) and precisions (Q, D, D) in the world,
        each quaternion on the side of its row's sign pair."""
        A, b = A[g.frames], b[g.frames]
        mu = (A @ g.means)[..., 0] + b
        lam = A @ g.precisions @ np.swapaxes(A, -1, -2).copy()
        reference = mu[g.sign_pairs, QUATERNION][g.pair_rows]                   # (Q, 4)
        flip = (mu[:, QUATERNION] * reference).sum(axis=1) < 0
        if flip.any():
            s = np.where(flip[:, None] & self._quaternion, -1.0, 1.0)           # (Q, D)
            mu, lam = mu * s, lam * s[:, :, None] * s[:, None, :]
        return mu, lam

    def _worst_frame_distance(self, x: np.ndarray, mu: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance (R,) of the nearest variant of each row's state ``x``
        (R, V, D) to its pairs' Gaussians (Q, D), (Q, D, D) in the world, in the frame that finds
        it least typical (the entity must keep every relation the mode holds to; an irrelevant
        frame's broad Gaussian never objects, where a product of broad Gaussians would be
        narrow); ``q`` and ``-q`` are one rotation, taken on each frame's mean's side."""
        g = self.entity_rows
        x = x[g.pair_rows]                                                       # (Q, V, D)
        away = (x[..., QUATERNION] * mu[:, None, QUATERNION]).sum(axis=2) < 0      # (Q, V)
        diff = np.where(away[..., None] & self._quaternion, -x, x) - mu[:, None]   # (Q, V, D)
        d2 = ((diff @ lam) * diff).sum(axis=2)                                   # (Q, V)
        return np.maximum.reduceat(d2, g.row_starts, axis=0).min(axis=1)

    def _log_pdf(self, x: np.ndarray, prec: np.ndarray, eta: np.ndarray) -> np.ndarray:
        """Log-densities (R,) of each row's likeliest variant of ``x`` (R, V, D), each quaternion
        with its better sign, under its weighted product Gaussian in information form ``prec``
        (R, D, D), ``eta`` (R, D, 1): one Cholesky factor gives the log-determinant and
        ``eta^T prec^-1 eta``, so that ``(x - m)^T prec (x - m) = x^T prec x - 2 x^T eta +
        eta^T prec^-1 eta`` needs no mean ``m``."""
        chol = np.linalg.cholesky(prec)
        w = np.linalg.solve(chol, eta)[..., 0]                                   # (R, D)
        half_logdet = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        signed = (x[:, :, None, :] * self._signs).reshape(len(x), -1, self.dim)   # (R, 2V, D)
        d2 = ((signed @ prec) * signed).sum(axis=2) - 2 * (signed @ eta)[..., 0]
        d2 = d2.min(axis=1) + (w * w).sum(axis=1)
        g = self.entity_rows
        return half_logdet - 0.5 * (g.dims * LOG_2PI + d2) + g.log_weights

    def _harmonic_means(self, values: np.ndarray) -> np.ndarray:
        """Per option (2, O), the harmonic means of the confidences and densities ``values``
        (2, S) over its entity slots (the densities' not over its gates); 0 where one is under
        ``TINY`` (the mean is then at most ``TINY`` times their number)."""
        kept = np.where(self._counted, values, 1.0)
        sums = np.add.reduceat(np.where(self._counted, 1.0 / np.maximum(kept, TINY), 0.0),
                               self.first_slot, axis=1)
        lowest = np.minimum.reduceat(kept, self.first_slot, axis=1)
        return self._n_counted / sums * (lowest >= TINY)


def gate_names(edge) -> list[str]:
    """The slot names of an edge's gates: ``"<object> (in place)"``, the object's state judged."""
    return [f"{g} {GATE}" for g in edge.gates]


def _stack(rows: list, dim: int) -> _Rows:
    """Rows ``(tpgmm, component, frames, slot, entity)`` padded to ``dim`` dimensions and to the
    most frames of any, in the order of their slots."""
    rows = sorted(rows, key=lambda row: row[3])
    n, frames = len(rows), max(len(row[2]) for row in rows)
    means, precisions = np.zeros((n, frames, dim)), np.zeros((n, frames, dim, dim))
    table, sign_frames = np.zeros((n, frames), dtype=int), np.zeros(n, dtype=int)
    for r, (t, c, f, _, _) in enumerate(rows):
        d = t.model.dim
        means[r, :len(f), :d] = t.model.means[c]
        precisions[r, :len(f), :d, :d] = t.model.local_precisions[c]
        precisions[r, 0, d:, d:] = np.eye(dim - d)
        table[r, :len(f)] = f
        sign_frames[r] = t.model.sign_references[0, c]
    slots = np.array([row[3] for row in rows], dtype=int)
    fed, starts = np.unique(slots, return_index=True)
    log_weights = np.log([t.model.weights[c] for t, c, *_ in rows])
    return _Rows(means[..., None], precisions, (np.arange(n), sign_frames), log_weights,
                 table, slots, fed, starts, np.array([row[4] for row in rows], dtype=int),
                 np.array([t.model.dim for t, *_ in rows], dtype=int))


def _stack_pairs(rows: list, dim: int) -> _Judged:
    """Rows ``(tpgmm, component, frames, slot, entity)`` as :class:`_Judged`, in the order of
    their slots: each row's frames its pairs, its dimensions padded to ``dim``."""
    rows = sorted(rows, key=lambda row: row[3])
    counts = np.array([len(row[2]) for row in rows])
    row_starts = np.r_[0, np.cumsum(counts)[:-1]]
    means, precisions = np.zeros((counts.sum(), dim)), np.zeros((counts.sum(), dim, dim))
    for r, (t, c, f, _, _) in enumerate(rows):
        d, at = t.model.dim, slice(row_starts[r], row_starts[r] + len(f))
        means[at, :d] = t.model.means[c]
        precisions[at, :d, :d] = t.model.local_precisions[c]
        precisions[row_starts[r], d:, d:] = np.eye(dim - d)
    slots = np.array([row[3] for row in rows], dtype=int)
    fed, starts = np.unique(slots, return_index=True)
    return _Judged(means[..., None], precisions, np.concatenate([row[2] for row in rows]),
                   np.repeat(np.arange(len(rows)), counts), row_starts,
                   row_starts + np.array([t.model.sign_references[0, c] for t, c, *_ in rows]),
                   np.log([t.model.weights[c] for t, c, *_ in rows]), slots, fed, starts,
                   np.array([row[4] for row in rows], dtype=int),
                   np.array([t.model.dim for t, *_ in rows], dtype=int))


def _frame_table(n: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """A table of ``n`` frames ``A`` (n, D, D), ``b`` (n, D) for a state of ``dim`` whose layout
    is a pose first, each to be set by :func:`_put_frames` (beyond the pose: the identity)."""
    A, b = np.zeros((n, dim, dim)), np.zeros((n, dim))
    A[:, range(POSE_DIM, dim), range(POSE_DIM, dim)] = 1.0
    return A, b


def _put_frames(A: np.ndarray, b: np.ndarray, start: int, poses: np.ndarray) -> None:
    """Rows ``start`` on of the table ``A``, ``b`` set to the frames at ``poses`` (N, 7), as
    :func:`~skillcell.models.frames.pose_frames` makes them, in fewer steps."""
    rows = slice(start, start + len(poses))
    q = poses[:, 3:] / np.sqrt(np.sum(poses[:, 3:] * poses[:, 3:], axis=1, keepdims=True))
    A[rows, :3, :3] = rotation_matrix(q)
    A[rows, QUATERNION, QUATERNION] = quaternion_left_matrix(q)
    b[rows, :3] = poses[:, :3]


def _shares(lam: np.ndarray) -> np.ndarray:
    """Each frame's share (R, P, 2) of its row's precision's trace over the position and over
    the orientation, from the frames' precisions in the world ``lam`` (R, P, D, D)."""
    diagonal = np.diagonal(lam, axis1=2, axis2=3)
    traces = np.stack([diagonal[..., :3].sum(axis=2), diagonal[..., QUATERNION].sum(axis=2)],
                      axis=2)
    return traces / traces.sum(axis=1, keepdims=True)


def _canonical(poses: np.ndarray) -> np.ndarray:
    """Poses (..., 7) with unit quaternions and ``qw >= 0``, as :meth:`TPGMM.in_frames` gives means."""
    poses = np.array(poses, float)
    poses[..., 3:7] = canonical_quaternion(normalize_quaternion(poses[..., 3:7]))
    return poses
