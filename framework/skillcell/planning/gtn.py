"""Geometric Task Networks (paper Sec. V-A-3, Alg. 1, and V-B, Alg. 2).

A GTN is a graph of skills with a virtual start and end node; each edge ``(a_k, a_l)`` holds
TP-GMMs (eq. 4) over what follows ``a_k`` when ``a_l`` comes next:

- one per free parameter ``p`` of ``a_l``: the frame (7,) it was given, in the frames of the robot
  base and of ``a_l``'s objects in the current state and in the goal;
- one per object ``o`` of ``a_l``: its pose (7,) in the frames of the robot base, ``a_l``'s other
  objects, ``a_l``'s free parameters and ``a_l``'s objects in the goal;
- a *gate* per other object of the goal: its pose in the frame of its goal, one component per
  mode, fitted where every plan of the mode had it at its goal and open (uninformative) where
  not: a skill is taken only when the objects its plans had finished are (the object a stack
  stands on in place before the next is picked). Gates count in the score, not in the density.

A skill that involves no object (a reset) is judged by the end effector's pose and gap (8,) in
the frames of the robot base and of every object's goal, and by the source skill's objects'
poses in the frames of the robot base and their goal, gating the others; the end node, and a
reset after the start, judge every object so.

Each TP-GMM has one component per mode of the edge (eq. 5), fitted to that mode's samples only: a
mode is a distinct discrete plan as the edge sees it, its skills that involve the edge's objects
(the target's, else the source's) and the resets right after them; an edge between two skills
without objects (a reset to the end) sees the whole plan. With one object that is the whole plan;
with several, an object's part of the plan is one mode whatever the others' parts. Component ``m``
of every TP-GMM of an edge is the same mode; its covariance has a floor (``PRIOR_*``) under the
scatter of the predicted states the plans hold, which is narrower than a physical cell's, and a
judged entity's positions are broadened by their scatter over all the edge's modes, weighted as
``POOLED`` samples (a mode of one or two plans would otherwise find every other place atypical). Online
(:meth:`GTN.decide`), for each outgoing edge and mode the free parameters are the component's mean
in the current and goal frames (eq. 6);
each judged entity gets

- a *confidence*: the chi-square tail of its squared Mahalanobis distance in the frame that finds
  it least typical, in [0, 1] whatever its dimension, so one ``threshold`` means the same for
  every edge (eq. 9); and
- a *density*: the mixture's density at it under the mode (the mode's weight, its share of the
  edge's plans, times its product Gaussian's density: eq. 7's pdf), per dimension (the geometric
  mean over its dimensions), which prefers the edge whose constraint is specific, and of an
  edge's modes the one seen more often (a mode of one or two plans has a broad covariance). A
  free parameter's scatter over a mode's few plans is shrunk towards its mean spread in each
  frame, so that a frame seen to vary one way is not taken to hold the parameter the others.

An entity that looks the same turned (the end effector by the gripper's ``ee_symmetry`` about
its approach axis, an object by its ``symmetry`` about its own axis) is judged in its nearest
variant, as the goal test takes it. The mode's score and density are their harmonic means over
the entities (eq. 7). Among the options whose score passes the threshold the densest is chosen
(eq. 8); if none passes, every edge is scored (eq. 10); if none passes then either, the state is
reported unrecoverable.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.jsonfile import expect_name, read_checked, write_checked
from skillcell.models.frames import POSE_DIM, Frame, Layout
from skillcell.models.gaussians import oas_shrunk
from skillcell.models.tpgmm import TPGMM, fit_tpgmm
from skillcell.placement import stance_of, surface_below
from skillcell.planning.problems import Problem, unmet
from skillcell.planning.scoring import GATE, CompiledEdges, FrameRef, Scored
from skillcell.planning.search import Plan
from skillcell.skills.parameters import carried_object
from skillcell.skills.symmetry import variants
from skillcell.state import CellState

START, END = "<start>", "<end>"
FORMAT = "skillcell-gtn"
FORMAT_VERSION = 1
EE = "<ee>"                   # the end effector, judged for skills without objects
OPEN = 1e6                    # an open gate's covariance, in priors: it never objects
# eq. (9): a score below this means the state is not as learned. On Task-1's 100 validation problems
# the chosen options of solved problems score above it 99.8 % of the time; 1e-9 let a failed
# grasp go on to a turn (success 96 %), 1e-6 gave 97 %, 1e-4 98 %, 1e-3 94 % (recovery loops)
THRESHOLD = 1e-4
# covariance prior (squared units): 2 cm, about 10 degrees, 1 cm of gap
PRIOR_POSITION, PRIOR_QUATERNION, PRIOR_GAP = 4e-4, 8e-3, 1e-4
POOLED = 1.0   # pseudo-samples of the edge's position scatter over all its modes in each mode



@dataclass(frozen=True)
class EdgeTPGMM:
    """One TP-GMM of an edge: its frames, the model, and the mode each component belongs to."""

    frames: tuple[FrameRef, ...]
    model: TPGMM
    modes: tuple[int, ...]


@dataclass(frozen=True)
class EdgeModel:
    """What follows ``source`` when ``target`` comes next: one TP-GMM per free parameter and one
    per judged entity, their frames, and the discrete plans (the modes) that hold the edge."""

    source: str
    target: str
    modes: tuple[tuple[str, ...], ...]
    counts: tuple[int, ...]
    params: dict[str, EdgeTPGMM]
    entities: dict[str, EdgeTPGMM]
    gates: dict[str, EdgeTPGMM] = field(default_factory=dict)


@dataclass
class Option:
    """One scored edge and mode: free values (point (3,) m or yaw (1,) rad) and their frames.
    ``density`` is the harmonic mean over the judged entities of the mode's weighted density at
    each (eq. 7's pdf), per dimension (the geometric mean over its dimensions)."""

    source: str
    skill: str
    mode: int
    plan: tuple[str, ...]
    score: float
    entities: dict[str, float]
    density: float = 0.0
    free: dict[str, np.ndarray] = field(default_factory=dict)
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    pulls: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"from": self.source, "skill": self.skill, "mode": self.mode, "plan": list(self.plan),
                "score": self.score, "density": self.density, "entities": self.entities,
                "free": {k: v.tolist() for k, v in self.free.items()}, "pulls": self.pulls}


@dataclass
class Decision:
    """The next skill and its parameters, or ``skill is None`` for an unrecoverable state; with
    what makes it explainable (Sec. V-B-4)."""

    node: str
    chosen: Option | None
    alternatives: list[Option]
    threshold: float
    recovery: dict[str, Any] | None
    seconds: float
    excluded: tuple[tuple[str, str, int], ...] = ()   # options tried at this state, not chosen again

    @property
    def skill(self) -> str | None:
        return self.chosen.skill if self.chosen else None

    def to_dict(self) -> dict[str, Any]:
        chosen = self.chosen.to_dict() if self.chosen else None
        decided_by = min(self.chosen.entities, key=self.chosen.entities.get) if self.chosen else None
        return {"node": self.node, "chosen": chosen, "decided_by": decided_by, "threshold": self.threshold,
                "alternatives": [o.to_dict() for o in self.alternatives], "recovery": self.recovery,
                "excluded": [{"from": f, "skill": k, "mode": m} for f, k, m in self.excluded],
                "t_ms": 1e3 * self.seconds}


def _layout(entity_dim: int) -> Layout:
    return Layout.pose_and(entity_dim - 7)


def _prior(layout: Layout) -> np.ndarray:
    reg = np.full(layout.dim, PRIOR_GAP)
    for s in layout.position_slices:
        reg[s] = PRIOR_POSITION
    for s in layout.quaternion_slices:
        reg[s] = PRIOR_QUATERNION
    return reg


class GTN:
    """``(V, E, f)``: nodes, edges and their models, for ``cell``."""

    def __init__(self, cell: Cell, edges: Sequence[EdgeModel], plans: Sequence[tuple[str, ...]],
                 provenance: Mapping[str, Any], threshold: float = THRESHOLD) -> None:
        self.cell, self.edges, self.plans = cell, list(edges), [tuple(p) for p in plans]
        self.provenance, self.threshold = dict(provenance), threshold
        self.out: dict[str, list[EdgeModel]] = {}
        for e in self.edges:
            self.out.setdefault(e.source, []).append(e)
        self._edge = {(e.source, e.target): e for e in self.edges}
        self.base = np.asarray(cell.robot.base, float)
        self._compiled: dict[str | None, CompiledEdges] = {}   # out of a node; None: every edge

    @property
    def nodes(self) -> list[str]:
        return sorted({e.source for e in self.edges} | {e.target for e in self.edges})

    def modes(self, source: str, target: str) -> int:
        """How many modes edge ``source -> target`` has (0 if there is no such edge)."""
        edge = self._edge.get((source, target))
        return len(edge.modes) if edge else 0

    def options_into(self, skills: Collection[str]) -> list[tuple[str, str, int]]:
        """Every option ``(source, skill, mode)`` of the edges into ``skills``."""
        return [(e.source, e.target, m) for e in self.edges if e.target in skills
                for m in range(len(e.modes))]

    @property
    def n_tpgmms(self) -> int:
        return sum(len(e.params) + len(e.entities) + len(e.gates) for e in self.edges)

    # -- Alg. 2 ---------------------------------------------------------------------------------
    def decide(self, node: str, state: CellState, goal: Mapping[str, np.ndarray],
               exclude: Collection[tuple[str, str, int]] = ()) -> Decision:
        """The next skill after ``node`` at ``state`` towards ``goal`` (object -> (7,) pose);
        options ``(source, skill, mode)`` in ``exclude`` (tried at this state: the arm could not
        reach the skill, or the end came with the goal not met) are not chosen, so the next best
        is, or recovery finds one elsewhere."""
        t0 = time.perf_counter()
        refs = self._frame_poses(state, goal)
        variants: dict[str, np.ndarray] = {}
        compiled, scored = self._scored(node, refs, state, variants)
        best = _best(compiled, scored, self.threshold, exclude)
        recovery = None
        if best is None:
            everywhere = self._scored(None, refs, state, variants)
            found = _best(*everywhere, self.threshold, exclude)
            highest = _highest(scored)
            if highest is None:
                reason = f"{node} has no outgoing edge"
            elif scored.scores[highest] >= self.threshold:
                reason = f"every option out of {node} that scores {self.threshold:g} was tried here"
            else:
                reason = (f"no edge out of {node} scores {self.threshold:g} "
                          f"(best {scored.scores[highest]:.3g})")
            shown = found if found is not None else _highest(everywhere[1])
            recovery = {"reason": reason,
                        "edges_scored": len(self.edges),
                        "best": (Option(node, "", 0, (), 0.0, {}) if shown is None
                                 else _option(*everywhere, shown)).to_dict(),
                        "recovered": found is not None}
            (compiled, scored), best = everywhere, found
        chosen = None if best is None else _option(compiled, scored, best)
        if chosen is not None:
            pulls = {n: scored.pulls[f] for n, f in compiled.free_of_option[best].items()}
            self._complete(chosen, pulls, state)
        alternatives = [chosen if o == best else _option(compiled, scored, o)
                        for o in _best_per_edge(compiled, scored)]
        return Decision(node, chosen, alternatives, self.threshold, recovery,
                        time.perf_counter() - t0, tuple(exclude))

    def options(self, node: str | None, state: CellState, goal: Mapping[str, np.ndarray]) -> list[Option]:
        """Every mode of every edge out of ``node`` (``None``: of every edge) scored at ``state``
        towards ``goal``, as :meth:`decide` weighs them (the chosen one's free values are made by
        :meth:`decide` only)."""
        compiled, scored = self._scored(node, self._frame_poses(state, goal), state, {})
        return [_option(compiled, scored, o) for o in np.flatnonzero(scored.valid)]

    def _scored(self, node: str | None, refs: Mapping[FrameRef, np.ndarray], state: CellState,
                variants: dict[str, np.ndarray]) -> tuple[CompiledEdges, Scored]:
        """Every mode of every edge out of ``node`` (``None``: of every edge) scored, with its
        density and free parameters' frames (:class:`~skillcell.planning.scoring.CompiledEdges`);
        ``variants`` keeps the judged entities' states between calls."""
        if node not in self._compiled:
            self._compiled[node] = CompiledEdges(self.edges if node is None else self.out.get(node, []))
        compiled = self._compiled[node]

        def entity_states(entity: str) -> np.ndarray:
            if entity not in variants:
                variants[entity] = self._variants(entity, self._entity_state(entity, state))
            return variants[entity]

        return compiled, compiled.score(refs, entity_states)

    def _complete(self, option: Option, pulls: Mapping[str, np.ndarray], state: CellState) -> None:
        """The chosen option's free values (for execution) and how each frame pulled them
        (``pulls``: per free parameter, each frame's shares (P, 2), as in :class:`Scored`)."""
        if option.skill == END:
            return
        edge = self._edge[(option.source, option.skill)]
        for name, t in edge.params.items():
            option.pulls[name] = _pulls(pulls[name][:len(t.frames)], t.frames)
            option.free[name] = free_value(self.cell, option.skill, name, option.frames[name], state)

    def _frame_poses(self, state: CellState, goal: Mapping[str, np.ndarray]) -> dict[FrameRef, np.ndarray]:
        refs: dict[FrameRef, np.ndarray] = {("robot", ""): self.base}
        refs.update({("now", o): p for o, p in state.objects.items()})
        refs.update({("goal", o): np.asarray(p, float) for o, p in goal.items()})
        return refs

    def _variants(self, entity: str, x: np.ndarray) -> np.ndarray:
        """The entity's state in each of its symmetric variants, judged by the nearest: the end
        effector's (the gripper's turns about its approach axis), an object's and its gate's (its
        turns about its own axis, as the goal test takes them)."""
        if entity == EE:
            return variants(x, self.cell.robot.ee_symmetry)
        return variants(x, self.cell.objects[entity.removesuffix(f" {GATE}")].symmetry)

    @staticmethod
    def _entity_state(entity: str, state: CellState) -> np.ndarray:
        if entity == EE:
            return np.append(state.ee, state.gripper)
        return state.objects[entity.removesuffix(f" {GATE}")]

    # -- files ----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        def tpgmm(t: EdgeTPGMM) -> dict[str, Any]:
            m = t.model
            return {"frames": [list(r) for r in t.frames], "dim": m.dim, "modes": list(t.modes),
                    "weights": m.weights.tolist(), "means": m.means.tolist(),
                    "covariances": m.covariances.tolist()}
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "cell": self.cell.name,
                "threshold": self.threshold, "provenance": self.provenance,
                "plans": [list(p) for p in self.plans],
                "edges": [{"from": e.source, "to": e.target, "modes": [list(m) for m in e.modes],
                           "counts": list(e.counts),
                           "params": {k: tpgmm(v) for k, v in e.params.items()},
                           "entities": {k: tpgmm(v) for k, v in e.entities.items()},
                           "gates": {k: tpgmm(v) for k, v in e.gates.items()}} for e in self.edges]}

    def save(self, path: str | Path) -> Path:
        """Write the GTN to ``path`` (JSON), atomically."""
        return write_checked(path, self.to_dict(), "gtn", "GTN file")


def _option(compiled: CompiledEdges, scored: Scored, o: int) -> Option:
    """Option ``o`` of ``compiled`` as ``scored`` finds it (its free values not made yet)."""
    i, m = compiled.options[o]
    e = compiled.edges[i]
    confidences = scored.confidences[compiled.slots_of_option[o]].tolist()
    frames = {n: scored.free[f] for n, f in compiled.free_of_option[o].items()}
    return Option(e.source, e.target, m, e.modes[m], float(scored.scores[o]),
                  dict(zip(compiled.names_of_option[o], confidences, strict=True)),
                  float(scored.densities[o]), frames=frames)


def _best(compiled: CompiledEdges, scored: Scored, threshold: float,
          exclude: Collection[tuple[str, str, int]] = ()) -> int | None:
    """Eq. (8) among the valid options that pass eq. (9) and are not excluded: the likeliest
    (density per dimension), the first of equals."""
    passing = scored.valid & (scored.scores >= threshold)
    passing[[compiled.index[k] for k in exclude if k in compiled.index]] = False
    if not passing.any():
        return None
    return int(np.argmax(np.where(passing, scored.densities, -np.inf)))


def _highest(scored: Scored) -> int | None:
    """The valid option that scores highest, the first of equals."""
    if not scored.valid.any():
        return None
    return int(np.argmax(np.where(scored.valid, scored.scores, -np.inf)))


def _best_per_edge(compiled: CompiledEdges, scored: Scored) -> list[int]:
    """The valid option of each edge that scores highest (the first of equals), highest first."""
    valid = np.flatnonzero(scored.valid)
    order = valid[np.argsort(-scored.scores[valid], kind="stable")]
    _, first = np.unique(compiled.option_edge[order], return_index=True)
    return order[np.sort(first)].tolist()


def _pulls(shares: np.ndarray, spec: Sequence[FrameRef]) -> dict[str, dict[str, float]]:
    """How much each frame of ``spec`` pulls a product mean: its share (P, 2) of the precision's
    trace over the position and over the orientation block."""
    out = {}
    for r, (position, orientation) in zip(spec, shares.tolist(), strict=True):
        out[":".join(x for x in r if x)] = {"position": round(position, 3),
                                            "orientation": round(orientation, 3)}
    return out


def free_value(cell: Cell, skill_name: str, name: str, frame: np.ndarray, state: CellState) -> np.ndarray:
    """The free value (a point (3,) on the surface under it, or a yaw (1,)) that gives the
    carried object the frame ``frame`` (7,)."""
    skill = cell.skill(skill_name)
    param = next(p for p in skill.free if p.name == name)
    carried = carried_object(skill)
    if param.kind == "position":
        return np.r_[frame[:2], surface_below(cell, frame, state.objects, exclude=carried)]
    return np.array([stance_of(cell.objects[carried], frame).yaw])


# -- Alg. 1 -------------------------------------------------------------------------------------
def _edge_specs(cell: Cell, source: str, target: str, goal_objects: Sequence[str]
                ) -> tuple[dict[str, tuple[FrameRef, ...]], dict[str, tuple[FrameRef, ...]],
                           list[str]]:
    """What edge ``source -> target`` models: its free parameters' and judged entities' frames,
    and the objects it gates (see the module)."""
    robot: FrameRef = ("robot", "")
    every_goal = tuple(("goal", o) for o in goal_objects)
    judged_by_goal = {**{o: (robot, ("goal", o)) for o in goal_objects}, EE: (robot, *every_goal)}
    if target == END:
        return {}, judged_by_goal, []
    skill = cell.skill(target)
    goals = tuple(("goal", o) for o in skill.objects if o in goal_objects)
    params = {p.name: (robot, *(("now", o) for o in skill.objects), *goals) for p in skill.free}
    free = tuple(("free", p.name) for p in skill.free)
    if not skill.objects:   # judged by the source's objects and the hand, gating the others
        about = set() if source == START else set(cell.skill(source).objects)
        if not about:
            return params, judged_by_goal, []
        judged = {k: v for k, v in judged_by_goal.items() if k == EE or k in about}
        return params, judged, [o for o in goal_objects if o not in about]
    entities = {o: (robot, *(("now", q) for q in skill.objects if q != o), *free, *goals)
                for o in skill.objects}
    return params, entities, [o for o in goal_objects if o not in skill.objects]


def learn_gtn(cell: Cell, plans: Sequence[tuple[Problem, Plan]], provenance: Mapping[str, Any] | None = None,
              threshold: float = THRESHOLD) -> GTN:
    """Alg. 1 from the hybrid search's plans."""
    if not plans:
        raise SkillcellError("no plans to learn a GTN from")
    samples: dict[tuple[str, str], list[tuple[tuple[str, ...], CellState, dict, dict]]] = {}
    for problem, plan in plans:
        skills = plan.skills
        states = [plan.initial] + [s.state for s in plan.steps]
        sequence = [START, *skills, END]
        for n in range(len(sequence) - 1):
            frames = plan.steps[n].frames if n < len(plan.steps) else {}
            edge = (sequence[n], sequence[n + 1])
            samples.setdefault(edge, []).append((_mode(cell, skills, *edge), states[n], frames,
                                                 problem.goal))
    goal_objects = sorted({o for p, _ in plans for o in p.goal})
    base = np.asarray(cell.robot.base, float)
    edges = []
    for (source, target), rows in samples.items():
        modes = tuple(dict.fromkeys(r[0] for r in rows))   # eq. (5): the distinct discrete plans
        params_spec, entities_spec, gated = _edge_specs(cell, source, target, goal_objects)
        params, entities = {}, {}
        for name, spec in params_spec.items():
            params[name] = _fit_modes(rows, modes, spec, lambda r, n=name: r[2][n], base, floor=False)
        for entity, spec in entities_spec.items():
            value = ((lambda r: np.r_[r[1].ee, r[1].gripper]) if entity == EE
                     else (lambda r, o=entity: r[1].objects[o]))
            entities[entity] = _fit_modes(rows, modes, spec, value, base, floor=True)
        gates = {o: _fit_gate(cell, rows, modes, o, base) for o in gated}
        counts = tuple(sum(r[0] == m for r in rows) for m in modes)
        edges.append(EdgeModel(source, target, modes, counts, params, entities, gates))
    prov = {"skillcell_version": __version__, "plans": len(plans), **(provenance or {})}
    return GTN(cell, edges, distinct_plans(plans), prov, threshold)


def _fit_modes(rows, modes, spec, value, base: np.ndarray, floor: bool) -> EdgeTPGMM:
    """One component per mode, fitted to that mode's rows only: ``value(row)`` seen from the
    frames ``spec``. With ``floor`` the prior is a floor under the covariances (for judging
    physical states), else one pseudo-sample (for choosing parameters as sharply as the plans do)
    over a scatter shrunk for its few samples (:func:`_shrunk`).
    (More components per mode, tried to follow relations that curve, over-fit the few samples a
    mode has: 17 of 40 validation problems solved against 24.)"""
    layout = _layout(len(value(rows[0])))
    weights, means, covs, of_mode = [], [], [], []
    pooled = (_position_scatter(np.array([[_frame(ref, r, layout, base).to_local(value(r))
                                           for ref in spec] for r in rows]), layout)
              if floor else None)
    for i, m in enumerate(modes):
        mine = [r for r in rows if r[0] == m]
        Z = np.array([[_frame(ref, r, layout, base).to_local(value(r)) for ref in spec] for r in mine])
        # the prior is one pseudo-sample; times (n + 1) it is a floor under the covariance instead, so
        # that many near-identical predicted states do not make the physical scatter look atypical
        reg = _prior(layout) * (len(mine) + 1 if floor else 1)
        fit = fit_tpgmm(Z, 1, layout, init="kmeans", reg_covar=reg).model
        weights.append(len(mine))
        means.append(fit.means[0])
        covs.append(fit.covariances[0] + POOLED / (len(mine) + POOLED) * pooled if floor
                    else _shrunk(fit.covariances[0], len(mine), reg, layout))
        of_mode.append(i)
    w = np.array(weights, float)
    return EdgeTPGMM(tuple(spec), TPGMM(w / w.sum(), np.array(means), np.array(covs), layout), tuple(of_mode))


def _fit_gate(cell: Cell, rows, modes, name: str, base: np.ndarray) -> EdgeTPGMM:
    """The gate of object ``name`` (see the module): per mode, its pose in the frame of its goal,
    fitted with the floor where every row of the mode has it at its goal (the goal test), else
    open (``OPEN`` times the prior)."""
    spec: tuple[FrameRef, ...] = (("goal", name),)
    layout = _layout(POSE_DIM)
    weights, means, covs = [], [], []
    for m in modes:
        mine = [r for r in rows if r[0] == m]
        Z = np.array([[_frame(spec[0], r, layout, base).to_local(r[1].objects[name])] for r in mine])
        placed = all(not unmet(cell, {name: r[1].objects[name]}, {name: r[3][name]}) for r in mine)
        reg = _prior(layout) * (len(mine) + 1)
        fit = fit_tpgmm(Z, 1, layout, init="kmeans", reg_covar=reg).model
        weights.append(len(mine))
        means.append(fit.means[0])
        covs.append(fit.covariances[0] if placed else np.diag(OPEN * _prior(layout))[None])
    w = np.array(weights, float)
    return EdgeTPGMM(spec, TPGMM(w / w.sum(), np.array(means), np.array(covs), layout),
                     tuple(range(len(modes))))


def _mode(cell: Cell, skills: Sequence[str], source: str, target: str) -> tuple[str, ...]:
    """The discrete plan ``skills`` as edge ``source -> target`` sees it (see the module)."""
    def objects(name: str) -> set[str]:
        return set() if name in (START, END) else set(cell.skill(name).objects)

    about = objects(target) or objects(source)
    if not about:
        return tuple(skills)
    kept = [s for i, s in enumerate(skills) if objects(s) & about
            or (not objects(s) and i > 0 and objects(skills[i - 1]) & about)]
    return tuple(kept)


def _position_scatter(Z: np.ndarray, layout: Layout) -> np.ndarray:
    """The scatter (P, D, D) of samples ``Z`` (N, P, D) over their position blocks only (zero
    elsewhere): positive semi-definite, so adding it to a covariance keeps that positive
    definite."""
    out = np.zeros((Z.shape[1], layout.dim, layout.dim))
    if len(Z) < 2:
        return out
    for s in layout.pose_starts:
        b = slice(s, s + 3)
        for p in range(Z.shape[1]):
            out[p, b, b] = np.cov(Z[:, p, b], rowvar=False)
    return out


def _shrunk(covariances: np.ndarray, n: int, reg: np.ndarray, layout: Layout) -> np.ndarray:
    """A mode's covariances (P, D, D), one per frame, fitted to ``n`` samples with the prior
    ``reg`` (D,) as one pseudo-sample, with each frame's sample scatter shrunk: each pose's
    position and orientation block towards its own mean spread
    (:func:`~skillcell.models.gaussians.oas_shrunk`), the covariances between blocks scaled by
    ``sqrt((1 - rho_a)(1 - rho_b))`` so that the whole stays positive definite. Two plans whose
    parameter lay 10 cm apart in the robot's frame and at one place in the goal's left both frames
    the prior's 2 cm across that line, so the target was the frames' average there (3.9 cm off
    the goal, seed 2 problem 75); shrunk, the robot's frame is broad every way and the goal's
    decides."""
    blocks = [b for s in layout.pose_starts for b in (slice(s, s + 3), slice(s + 3, s + POSE_DIM))]
    sample = ((n + 1) * covariances - np.diag(reg)) / n    # undoes the M-step's (S + reg) / (n + 1)
    out = []
    for S in sample:
        keep, spread = np.ones(len(reg)), np.zeros((len(reg), len(reg)))
        for b in blocks:
            shrunk, rho = oas_shrunk(S[b, b], n)
            keep[b] = np.sqrt(1 - rho)
            spread[b, b] = shrunk - (1 - rho) * S[b, b]      # rho times the block's mean spread
        out.append(keep[:, None] * S * keep[None, :] + spread)
    return (n * np.array(out) + np.diag(reg)) / (n + 1)


def _frame(ref: FrameRef, row, layout: Layout, base: np.ndarray) -> Frame:
    kind, name = ref
    _, state, frames, goal = row
    pose = {"robot": lambda: base, "now": lambda: state.objects[name],
            "goal": lambda: goal[name], "free": lambda: frames[name]}[kind]()
    return Frame.from_pose(pose, layout)


def load_gtn(path: str | Path, cell: Cell) -> GTN:
    """Read a GTN file written for ``cell``; refuses another format, version or cell, a file
    that breaks the schema, names the cell does not have (skills, objects, free parameters),
    or arrays that disagree with their frames, naming the field."""
    path = Path(path)
    data = read_checked(path, "gtn", FORMAT, FORMAT_VERSION, "GTN file")
    if data["cell"] != cell.name:
        raise SkillcellError(f"the GTN is for cell {data['cell']}, not {cell.name}", path=path,
                             field="/cell", value=data["cell"])
    for i, plan in enumerate(data["plans"]):
        for j, skill in enumerate(plan):
            expect_name(skill, cell.skills, f"a skill of cell {cell.name}", path,
                        f"/plans/{i}/{j}")
    edges: dict[tuple[str, str], EdgeModel] = {}
    for i, e in enumerate(data["edges"]):
        edge = _edge_from_dict(e, cell, path, f"/edges/{i}")
        if (edge.source, edge.target) in edges:
            raise SkillcellError(f"expected one edge from {edge.source} to {edge.target}",
                                 path=path, field=f"/edges/{i}/to", value=edge.target)
        edges[edge.source, edge.target] = edge
    return GTN(cell, list(edges.values()), [tuple(p) for p in data["plans"]], data["provenance"],
               data["threshold"])


def _edge_from_dict(e: Mapping[str, Any], cell: Cell, path: Path, field_: str) -> EdgeModel:
    """One edge of a GTN file (at ``field_``), its names checked against ``cell``."""
    expect_name(e["from"], {START, *cell.skills}, f"{START} or a skill of cell {cell.name}", path,
                f"{field_}/from")
    expect_name(e["to"], {END, *cell.skills}, f"{END} or a skill of cell {cell.name}", path,
                f"{field_}/to")
    for j, mode in enumerate(e["modes"]):
        for k, skill in enumerate(mode):
            expect_name(skill, cell.skills, f"a skill of cell {cell.name}", path,
                        f"{field_}/modes/{j}/{k}")
    if len(e["counts"]) != len(e["modes"]):
        raise SkillcellError(f"expected a count for each of the {len(e['modes'])} modes",
                             path=path, field=f"{field_}/counts", value=e["counts"])
    free = [] if e["to"] == END else [p.name for p in cell.skill(e["to"]).free]
    missing = sorted(set(free) - set(e["params"]))
    if missing:
        raise SkillcellError(f"expected a model of every free parameter of {e['to']}", path=path,
                             field=f"{field_}/params", value=missing)
    frames = {"robot": {""}, "now": cell.objects, "goal": cell.objects, "free": free}
    dims = {"params": dict.fromkeys(free, POSE_DIM),
            "entities": {EE: POSE_DIM + 1, **dict.fromkeys(cell.objects, POSE_DIM)}}
    models: dict[str, dict[str, EdgeTPGMM]] = {}
    dims["gates"] = dict.fromkeys(cell.objects, POSE_DIM)
    for part, wanted in (("params", "a free parameter of " + e["to"]),
                         ("entities", f"{EE} or an object of cell {cell.name}"),
                         ("gates", f"an object of cell {cell.name}")):
        models[part] = {}
        for name, t in e.get(part, {}).items():
            g = f"{field_}/{part}/{name}"
            expect_name(name, dims[part], wanted, path, g)
            if t["dim"] != dims[part][name]:
                raise SkillcellError(f"expected dimension {dims[part][name]} for {name}",
                                     path=path, field=f"{g}/dim", value=t["dim"])
            for j, (kind, frame) in enumerate(t["frames"]):
                # the schema's prefixItems, a draft 2020-12 keyword, is not seen by fastjsonschema
                expect_name(kind, frames, "a kind of frame", path, f"{g}/frames/{j}/0")
                expect_name(frame, frames[kind], f"a {kind} frame", path, f"{g}/frames/{j}/1")
            models[part][name] = _tpgmm_from_dict(t, len(e["modes"]), path, g)
    return EdgeModel(e["from"], e["to"], tuple(tuple(m) for m in e["modes"]), tuple(e["counts"]),
                     models["params"], models["entities"], models["gates"])


def _tpgmm_from_dict(t: Mapping[str, Any], n_modes: int, path: Path, field_: str) -> EdgeTPGMM:
    """One TP-GMM of an edge of ``n_modes`` modes, refused if its arrays disagree."""
    try:
        w, mu, cov = (np.array(t[k], float) for k in ("weights", "means", "covariances"))
        model = TPGMM(w, mu, cov, _layout(t["dim"]))
    except (ValueError, TypeError) as err:   # ragged, or not numbers
        raise SkillcellError(f"inconsistent arrays: {err}", path=path, field=field_) from None
    modes = t["modes"]
    if (model.n_frames != len(t["frames"]) or model.n_components != len(modes)
            or set(modes) != set(range(n_modes))):
        raise SkillcellError(f"{model.n_frames} frames and {model.n_components} components for "
                             f"{len(t['frames'])} frames, {len(modes)} component modes and "
                             f"{n_modes} modes", path=path, field=field_)
    return EdgeTPGMM(tuple(tuple(r) for r in t["frames"]), model, tuple(modes))


def distinct_plans(plans: Sequence[tuple[Problem, Plan]]) -> list[tuple[str, ...]]:
    """The distinct discrete plans ``xi_d`` in order of first appearance."""
    return list(dict.fromkeys(p.skills for _, p in plans))

