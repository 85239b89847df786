"""A skill's precondition and effect models (paper eq. 1, gamma_1 and gamma_T): TP-GMMs over the
system state before and after the skill, ``s = [ee pose (7), gap (1), pose of each involved object
(7 each)]``, in frames of the state before it (the robot base, each involved object) and, for the
effect, the free targets too. Learned from the first and last sample of each demonstration.

The confidence of a state is the chi-square survival probability of its squared Mahalanobis
distance to the nearest component, in [0, 1], so one threshold means the same for skills whose
states have different dimensions. The end effector's symmetry is taken out as for the trajectory
model: demonstrations are turned to agree before learning, a state is judged in its best variant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.special import chdtrc

from skillcell.demonstrations import Demonstration
from skillcell.errors import SkillcellError
from skillcell.models.frames import POSE_DIM, Frame, Layout
from skillcell.models.tpgmm import TPGMM, Init, fit_tpgmm
from skillcell.skills.prior import covariance_prior
from skillcell.skills.symmetry import canonical_turns, turn_state, variants
from skillcell.skills.trajectory import MIN_DEMONSTRATIONS, ROBOT

DEMOS_PER_COMPONENT = 8   # demonstrations per precondition component, at least
CACHED_FRAMES = 4096      # models put in frames kept per condition model (a search asks again)
INIT: Init = "kmeans++"   # EM's initialisation (tools/compare_models.py measures the choices)
N_INIT = 5                # EM runs from greedy k-means++, the most likely kept
ORDER_DECIMALS = 6        # decimals of the means that order a model's components


def state_layout(n_objects: int) -> Layout:
    """The layout of ``[ee pose, gap, object poses...]``: pose blocks at 0, 8, 15, ..."""
    return Layout(POSE_DIM + 1 + POSE_DIM * n_objects, (0, *(8 + POSE_DIM * i for i in range(n_objects))))


def state_vector(ee: np.ndarray, gap: float, poses: Mapping[str, np.ndarray],
                 objects: Sequence[str]) -> np.ndarray:
    """``(8 + 7 n,)`` system state of the objects ``objects`` (in that order)."""
    return np.concatenate([ee, [gap], *(poses[o] for o in objects)])


@dataclass(frozen=True)
class ConditionModel:
    """A TP-GMM over the state of ``objects``, in the frames ``frames`` (names, in order), of an
    end effector that is the same turned by ``2 pi / ee_symmetry`` about its z."""

    skill: str
    objects: tuple[str, ...]
    frames: tuple[str, ...]
    model: TPGMM
    ee_symmetry: int = 1
    _in_frames: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def layout(self) -> Layout:
        return state_layout(len(self.objects))

    def _gmm(self, frame_poses: Mapping[str, np.ndarray]):
        missing = [n for n in self.frames if n not in frame_poses]
        if missing:
            raise SkillcellError(f"skill {self.skill} needs the poses of frames {', '.join(missing)}")
        poses = [np.asarray(frame_poses[n], float) for n in self.frames]
        key = b"".join(p.tobytes() for p in poses)
        gmm = self._in_frames.get(key)
        if gmm is None:
            if len(self._in_frames) >= CACHED_FRAMES:
                self._in_frames.clear()
            layout = self.layout
            gmm = self._in_frames[key] = self.model.in_frames([Frame.from_pose(p, layout)
                                                               for p in poses])
        return gmm

    def log_likelihood(self, state: np.ndarray, frame_poses: Mapping[str, np.ndarray]) -> float:
        """Log-density (nats) of ``state`` (its likeliest end-effector variant) under the model put
        in these frames."""
        return float(self._gmm(frame_poses).log_pdf(variants(state, self.ee_symmetry)).max())

    def confidence(self, state: np.ndarray, frame_poses: Mapping[str, np.ndarray]) -> float:
        """In [0, 1]: how typical ``state`` is of what the model has seen (see the module)."""
        gmm = self._gmm(frame_poses)
        return float(chdtrc(gmm.dim, gmm.mahalanobis2(variants(state, self.ee_symmetry)).min()))

    def predict(self, frame_poses: Mapping[str, np.ndarray]) -> np.ndarray:
        """The expected state (mean of the heaviest component) in these frames."""
        gmm = self._gmm(frame_poses)
        return gmm.means[int(np.argmax(gmm.weights))]


def condition_data(demos: Sequence[Demonstration], at: int, frames: tuple[str, ...],
                   ee_symmetry: int) -> np.ndarray:
    """``(M, P, 8 + 7 n)`` the state at sample ``at`` of each of the ``M`` demonstrations, seen
    from each of ``frames``, the end effector turned as the demonstrations agree."""
    objects = demos[0].objects
    layout = state_layout(len(objects))
    Z = []
    for d, k in zip(demos, canonical_turns(demos, ee_symmetry), strict=True):
        s = turn_state(state_vector(d.ee[at], d.gripper[at], {o: d.poses[o][at] for o in objects}, objects),
                       k, ee_symmetry)
        Z.append([Frame.from_pose(d.frames[n], layout).to_local(s) for n in frames])
    return np.array(Z)


def fit_condition(Z: np.ndarray, layout: Layout, n_components: int | None, *,
                  init: Init = INIT, n_init: int = N_INIT, seed: int = 0) -> TPGMM:
    """A condition model of states ``Z`` (M, P, D): ``n_components``, or as many as the BIC
    prefers with at least ``DEMOS_PER_COMPONENT`` states each; ``init`` and ``n_init`` as in
    :func:`~skillcell.models.tpgmm.fit_tpgmm`."""
    options = dict(init=init, n_init=n_init, reg_covar=covariance_prior(layout), seed=seed)
    if n_components is not None:
        return in_order(fit_tpgmm(Z, n_components, layout, **options).model)
    fits = []
    for k in range(1, max(1, len(Z) // DEMOS_PER_COMPONENT) + 1):
        try:
            fits.append(fit_tpgmm(Z, k, layout, **options).model)
        except ValueError:   # the states form fewer than k clusters
            break
    return in_order(min(fits, key=lambda m: _bic(m, Z)))


def in_order(model: TPGMM) -> TPGMM:
    """``model`` with its components sorted by their means in the first frame (rounded to
    ``ORDER_DECIMALS``): the same mixture in one order, whichever of the EM runs that reach
    one optimum with its components permuted was kept."""
    order = np.lexsort(np.round(model.means[:, 0], ORDER_DECIMALS).T[::-1])
    return TPGMM(model.weights[order], model.means[order], model.covariances[order],
                 model.layout)


def _fit(demos: Sequence[Demonstration], at: int, frames: tuple[str, ...],
         n_components: int | None, ee_symmetry: int, seed: int) -> ConditionModel:
    if len(demos) < MIN_DEMONSTRATIONS:
        raise SkillcellError(f"skill {demos[0].skill if demos else '?'} has {len(demos)} "
                             f"demonstrations; at least {MIN_DEMONSTRATIONS} are needed to "
                             "learn it")
    objects = demos[0].objects
    Z = condition_data(demos, at, frames, ee_symmetry)
    model = fit_condition(Z, state_layout(len(objects)), n_components, seed=seed)
    return ConditionModel(demos[0].skill, objects, frames, model, ee_symmetry)


def _bic(model: TPGMM, Z: np.ndarray) -> float:
    """Bayesian information criterion of ``model`` on ``Z`` (N, P, D): lower is better."""
    k, p, d = model.means.shape
    parameters = k - 1 + k * p * (d + d * (d + 1) // 2)
    return parameters * np.log(len(Z)) - 2 * float(model.log_likelihood(Z).sum())


def learn_precondition(demos: Sequence[Demonstration], *, n_components: int | None = None,
                       ee_symmetry: int = 1, seed: int = 0) -> ConditionModel:
    """gamma_1: the state before the skill, in the frames of the robot and the objects involved.
    Without ``n_components``, as many components as the Bayesian information criterion prefers,
    with at least ``DEMOS_PER_COMPONENT`` demonstrations each (a skill started from several
    kinds of situation, such as a reset, needs one per kind)."""
    objects = demos[0].objects if demos else ()
    return _fit(demos, 0, (ROBOT, *objects), n_components, ee_symmetry, seed)


def learn_effect(demos: Sequence[Demonstration], *, n_components: int = 1, ee_symmetry: int = 1,
                 seed: int = 0) -> ConditionModel:
    """gamma_T: the state after the skill, in the frames of the state before it and its free targets."""
    return _fit(demos, -1, tuple(demos[0].frames) if demos else (), n_components, ee_symmetry, seed)
