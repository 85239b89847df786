"""A GTN's edges compiled into arrays for the online query (Alg. 2's inner loop).

Every component of every TP-GMM on the edges out of one node becomes a row of a few stacked
arrays, grouped by shape (dimension ``D``, number of frames ``P``) and by what they judge. One
decision is then a handful of vectorised passes, whatever the number of edges and modes:

1. the free parameters of every edge and mode (eq. 6): each parameter component's product
   Gaussian in the current and goal frames, its mean the parameter's frame;
2. every judged entity under every mode, in the frames of the state, the goal and the mode's free
   parameters: its *confidence*, the chi-square tail of its squared Mahalanobis distance in the
   frame that finds it least typical (eq. 9), and its *density* per dimension under the mode's
   weighted product Gaussian (eq. 7's pdf).

A mode's score and density are their harmonic means over the entities the edge judges (eq. 7).
See :mod:`skillcell.planning.gtn` for what the TP-GMMs hold.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtrc

from skillcell.models.frames import (
    Layout,
    canonical_quaternion,
    normalize_quaternion,
    pose_frames,
    pose_rotations,
)
from skillcell.models.gaussians import LOG_2PI
from skillcell.models.tpgmm import product_in_frames

FrameRef = tuple[str, str]    # ("robot", ""), ("now", object), ("goal", object) or ("free", parameter)
IDENTITY = np.array([0.0, 0, 0, 0, 0, 0, 1])   # stands in for a frame the state lacks
TINY = 1e-300   # a score or density below this is 0 (its reciprocal stays finite)
GATE = "(in place)"   # a gate's slot is named "<object> (in place)" (see gtn.py)


@dataclass(frozen=True)
class _Rows:
    """Components of one shape and one judged entity (``None``: free parameters): their local
    Gaussians, the rows of the frame table they are seen from, and the output slot each feeds
    (a free parameter's value, or an entity under a mode)."""

    layout: Layout
    entity: str | None
    means: np.ndarray            # (R, P, D)
    precisions: np.ndarray       # (R, P, D, D)
    sign_references: np.ndarray  # (B, R)
    log_weights: np.ndarray      # (R,) each component's mixture weight
    frames: np.ndarray           # (R, P) rows of the frame table
    slots: np.ndarray            # (R,), in order
    fed: np.ndarray              # the distinct slots, in order
    starts: np.ndarray           # the row where each begins


@dataclass(frozen=True)
class Scored:
    """One decision's options as :meth:`CompiledEdges.score` finds them: the indices (into
    :attr:`CompiledEdges.options`) of those whose frames all exist, and for every option its
    score and density, for every entity slot its confidence, for every free slot its frame (7,)."""

    valid: list[int]
    scores: np.ndarray        # (O,)
    densities: np.ndarray     # (O,)
    confidences: np.ndarray   # (S,)
    free: np.ndarray          # (F, 7)


class CompiledEdges:
    """The edges ``edges`` (:class:`~skillcell.planning.gtn.EdgeModel`) as stacked rows.

    ``options`` are their (edge, mode) pairs in order; each judges the edge's entities, one
    entity slot each (``slots_of_option``, numbered in turn), and has a free slot per free
    parameter (``free_of_option``). The frame table of a decision holds the frames of ``refs``
    (the robot base, objects now and in the goal) and then one per free slot."""

    def __init__(self, edges: Sequence) -> None:
        self.edges = list(edges)
        specs = [[*e.params.values(), *e.entities.values(), *e.gates.values()] for e in self.edges]
        self.needs = [{r for t in ts for r in t.frames if r[0] != "free"} for ts in specs]
        self.refs: list[FrameRef] = sorted(set().union(*self.needs))
        at = {r: i for i, r in enumerate(self.refs)}
        self.options = [(i, m) for i, e in enumerate(self.edges) for m in range(len(e.modes))]
        free_at, entity_at = {}, {}
        self.free_of_option: list[dict[str, int]] = []
        self.slots_of_option: list[list[int]] = []
        for i, m in self.options:
            e = self.edges[i]
            self.free_of_option.append({name: free_at.setdefault((i, name, m), len(free_at))
                                        for name in e.params})
            self.slots_of_option.append([entity_at.setdefault((i, entity, m), len(entity_at))
                                         for entity in (*e.entities, *gate_names(e))])
        # every option judges at least one entity, its slots numbered in turn, gates last
        self.first_slot = np.array([slots[0] for slots in self.slots_of_option], dtype=int)
        self.dense = np.ones(len(entity_at), bool)   # the slots the density counts: not gates
        for (i, entity, _), slot in entity_at.items():
            self.dense[slot] = entity not in gate_names(self.edges[i])
        self.n_free = len(free_at)
        params, entities = {}, {}
        for i, e in enumerate(self.edges):
            for name, t in e.params.items():
                for c in range(len(e.modes)):   # component m is mode m's
                    rows = params.setdefault((t.model.dim, len(t.frames)), [])
                    rows.append((t, c, [at[r] for r in t.frames], free_at[(i, name, c)]))
            for entity, t in [*e.entities.items(), *zip(gate_names(e), e.gates.values(), strict=True)]:
                for c, m in enumerate(t.modes):
                    frames = [len(at) + free_at[(i, r[1], m)] if r[0] == "free" else at[r] for r in t.frames]
                    rows = entities.setdefault((t.model.dim, len(t.frames), entity), [])
                    rows.append((t, c, frames, entity_at[(i, entity, m)]))
        self.param_rows = [_stack(rows, None) for rows in params.values()]
        self.entity_rows = [_stack(rows, key[2]) for key, rows in entities.items()]
        self.slot_dims = np.ones(len(entity_at), dtype=int)
        for g in self.entity_rows:
            self.slot_dims[g.slots] = g.layout.dim

    def score(self, refs: Mapping[FrameRef, np.ndarray],
              entity_states: Callable[[str], np.ndarray]) -> Scored:
        """Every option scored. ``refs`` gives the poses (7,) of the decision's frames (an option
        that needs one it lacks is not valid), ``entity_states(entity)`` the judged entity's
        state in each of its symmetric variants (V, D)."""
        poses = np.array([refs.get(r, IDENTITY) for r in self.refs], float).reshape(-1, 7)
        rotations = pose_rotations(poses)
        free = IDENTITY * np.ones((self.n_free, 1))
        for g in self.param_rows:   # eq. (6): the frames of the free parameters
            A, b = pose_frames(poses, g.layout, rotations)
            mean, _ = product_in_frames(A[g.frames], b[g.frames], g.means, g.precisions, g.sign_references,
                                        g.layout)
            free[g.slots] = _canonical(mean[:, :7])
        everything = np.concatenate([poses, free])
        rotations = tuple(np.concatenate(pair) for pair in zip(rotations, pose_rotations(free), strict=True))
        tables: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        d2 = np.inf * np.ones(len(self.slot_dims))
        log_density = -d2
        for g in self.entity_rows:
            if g.layout.dim not in tables:
                tables[g.layout.dim] = pose_frames(everything, g.layout, rotations)
            A, b = tables[g.layout.dim]
            A, b = A[g.frames], b[g.frames]                                          # (R, P, D, D), (R, P, D)
            v = entity_states(g.entity)                                              # (V, D)
            d2[g.fed] = np.minimum.reduceat(_worst_frame_distance(g, A, b, v).min(axis=1), g.starts)
            mean, prec = product_in_frames(A, b, g.means, g.precisions, g.sign_references, g.layout)
            log_pdf = _log_pdf(v, mean, prec, g.layout).max(axis=0) + g.log_weights
            log_density[g.fed] = np.maximum.reduceat(log_pdf, g.starts)
        confidence = chdtrc(self.slot_dims, d2)
        density = np.exp(log_density / self.slot_dims)
        valid = [o for o, (i, _) in enumerate(self.options) if self.needs[i] <= refs.keys()]
        every = np.ones(len(self.dense), bool)
        return Scored(valid, self._harmonic_means(confidence, every),
                      self._harmonic_means(density, self.dense), confidence, free)

    def _harmonic_means(self, values: np.ndarray, counted: np.ndarray) -> np.ndarray:
        """Per option (O,), the harmonic mean of ``values`` (S,) over its ``counted`` entity slots;
        0 where one is under ``TINY`` (the mean is then at most ``TINY`` times their number)."""
        kept = np.where(counted, values, 1.0)
        n = np.add.reduceat(counted.astype(float), self.first_slot)
        sums = np.add.reduceat(np.where(counted, 1.0 / np.maximum(kept, TINY), 0.0), self.first_slot)
        return n / sums * (np.minimum.reduceat(kept, self.first_slot) >= TINY)


def gate_names(edge) -> list[str]:
    """The slot names of an edge's gates: ``"<object> (in place)"``, the object's state judged."""
    return [f"{g} {GATE}" for g in edge.gates]


def _stack(rows: list, entity: str | None) -> _Rows:
    rows = sorted(rows, key=lambda row: row[3])
    slots = np.array([s for _, _, _, s in rows], dtype=int)
    fed, starts = np.unique(slots, return_index=True)
    t0 = rows[0][0]
    return _Rows(t0.model.layout, entity,
                 np.array([t.model.means[c] for t, c, _, _ in rows]),
                 np.array([t.model.local_precisions[c] for t, c, _, _ in rows]),
                 np.array([t.model.sign_references[:, c] for t, c, _, _ in rows]).T,
                 np.log([t.model.weights[c] for t, c, _, _ in rows]),
                 np.array([f for _, _, f, _ in rows], dtype=int), slots, fed, starts)


def _worst_frame_distance(g: _Rows, A: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance (R, V) of each variant of the state ``v`` (V, D) to each row's
    local Gaussian, in the frame that finds it least typical (the entity must keep every relation
    the mode holds to; an irrelevant frame's broad Gaussian never objects, where a product of
    broad Gaussians would be narrow); ``q`` and ``-q`` are one rotation."""
    local = np.einsum("rpji,vrpj->rvpi", A, v[:, None, None, :] - b)          # (R, V, P, D)
    diff = local - g.means[:, None]
    for qs in g.layout.quaternion_slices:
        flip = np.einsum("rvpd,rpd->rvp", local[..., qs], g.means[..., qs]) < 0
        diff[..., qs] = np.where(flip[..., None], -local[..., qs] - g.means[:, None, :, qs], diff[..., qs])
    return (np.einsum("rvpd,rpde->rvpe", diff, g.precisions) * diff).sum(axis=3).max(axis=2)


def _log_pdf(v: np.ndarray, mean: np.ndarray, prec: np.ndarray, layout: Layout) -> np.ndarray:
    """Log-densities (V, R) of the states ``v`` (V, D) under R Gaussians (R, D), (R, D, D) in
    precision form, each quaternion block taken with its better sign (``q`` and ``-q`` are one
    rotation)."""
    blocks = layout.quaternion_slices
    best = np.full((len(v), len(mean)), np.inf)
    for signs in itertools.product((1.0, -1.0), repeat=len(blocks)):
        x = v.copy()
        for qs, sign in zip(blocks, signs, strict=True):
            x[:, qs] *= sign
        diff = x[:, None] - mean                                                 # (V, R, D)
        best = np.minimum(best, (np.einsum("vrd,rde->vre", diff, prec) * diff).sum(axis=2))
    return 0.5 * np.linalg.slogdet(prec)[1] - 0.5 * (mean.shape[-1] * LOG_2PI + best)


def _canonical(poses: np.ndarray) -> np.ndarray:
    """Poses (..., 7) with unit quaternions and ``qw >= 0``, as :meth:`TPGMM.in_frames` gives means."""
    poses = np.array(poses, float)
    poses[..., 3:7] = canonical_quaternion(normalize_quaternion(poses[..., 3:7]))
    return poses
