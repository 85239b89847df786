"""A skill's trajectory model (paper eq. 2): a TP-HSMM over the end-effector pose and the
commanded finger gap, ``x = [x, y, z, qx, qy, qz, qw, gap]`` (m; commanded, since fingers closed
on an object stop short of it), in the task-parameter frames every demonstration
records (the robot base, each object involved, each free target), learned only from recordings.
A skill whose only recorded frame is the robot's (it involves no object: sending the arm home)
is also learned in ``START``, where the end effector is when it starts, so that how it leaves
(up first, clear of what it let go) holds from every start.
The end effector's symmetry is taken out before learning and tried in each variant online
(:mod:`skillcell.skills.symmetry`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import logsumexp

from skillcell.demonstrations import Demonstration
from skillcell.errors import SkillcellError
from skillcell.models.frames import Frame, Layout, project
from skillcell.models.hsmm import TPHSMM, fit_tphsmm, fit_tphsmm_choosing
from skillcell.models.lqt import lqt_recursive, stepwise_targets
from skillcell.skills.prior import covariance_prior
from skillcell.skills.symmetry import canonical_turns, turn, turn_state, variants

LAYOUT = Layout.pose_and(1)   # end-effector pose and finger gap, D = 8
MIN_DEMONSTRATIONS = 3
DEFAULT_COMPONENTS = 8
COMPONENT_CHOICES = (4, 6, 8, 10, 12)   # counts the BIC chooses among for HSMM EM
VARIANT_NATS = 10.0   # a variant of the end effector this much less likely a start is not tried
LONG_WAY_FROM = np.radians(30)   # a turn this large is also tried the long way round
TILT_KEPT = np.radians(20)   # a turn that tilts the vertical less than this is a turn about it
FREE_ORIENTATION = 1e2   # variance added to an orientation target let free
GAP_MOVED = 0.01   # m: a stay whose finger gap differs this much from the start's grasps or lets go
ROBOT = "robot"      # the frame of the robot base, recorded with every demonstration
START = "<start>"   # frame: the end effector's position at the skill's start, the world's axes


@dataclass(frozen=True)
class TrajectoryModel:
    """The TP-HSMM of a skill, the names of its frames in the order it takes them, the sample
    period (s) of the demonstrations it was learned from, and the end effector's symmetry
    (the same turned by ``2 pi / ee_symmetry`` about its z)."""

    skill: str
    model: TPHSMM
    frames: tuple[str, ...]
    dt: float
    ee_symmetry: int = 1

    def frames_at(self, poses: Mapping[str, np.ndarray], x_now: np.ndarray | None = None
                  ) -> list[Frame]:
        """The task parameters for frame poses ``name -> (7,)`` (world); ``START`` from the
        end-effector pose ``x_now`` (7+,) if the model has it."""
        if START in self.frames and x_now is not None:
            poses = {**poses, START: start_frame(x_now)}
        missing = [n for n in self.frames if n not in poses]
        if missing:
            raise SkillcellError(f"skill {self.skill} needs the poses of frames {', '.join(missing)}")
        return [Frame.from_pose(poses[n], LAYOUT) for n in self.frames]

    def retrieve(self, x_now: np.ndarray, poses: Mapping[str, np.ndarray]) -> np.ndarray:
        """The first of :meth:`references`."""
        return next(self.references(x_now, poses))

    def references(self, x_now: np.ndarray, poses: Mapping[str, np.ndarray], *,
                   holding: bool = False) -> Iterator[np.ndarray]:
        """References (T, 8) from the current end-effector pose and gap ``x_now`` (8,) on, to try
        in order: the most likely stays of the TP-HSMM in these frames tracked by LQT, one row per
        ``dt``, starting at ``x_now``. One per variant of the end effector's symmetry as likely a
        start as the likeliest (within ``VARIANT_NATS``; a held object's grasp leaves one),
        likeliest first. Then, for a turn of more than ``LONG_WAY_FROM``, the same with the
        orientation of the approach let free (the stays after the first, up to the one before
        the fingers move, or else the last; demonstrations that turned different ways blur them,
        and the hand does not turn on its way down to a grasp or a release), and the same the
        long way round (the wrist may reach
        only that way, as a person then turns). Then all of that again from the end effector's
        unlikely variants, whose motion the symmetric gripper makes the same way (from a wrist
        at its limit only the turned motion may be reachable). While ``holding`` an object,
        neither is the same motion for the object unless the turn is about the vertical (it
        would roll against the surface, or be held the other way up), so then both are only
        taken for such a turn. Made as they are asked for."""
        gmm = self.model.in_frames(self.frames_at(poses, x_now))
        chain, n = self.model.chain, self.ee_symmetry
        starts = variants(x_now, n)
        log_obs = gmm.component_log_pdf(starts)                     # (n, K)
        start_logp = logsumexp(log_obs + chain.log_initial, axis=1)
        order = np.argsort(-start_logp, kind="stable")
        likely = order[start_logp[order] >= start_logp[order[0]] - VARIANT_NATS]
        for unlikely, group in ((False, likely), (True, order[len(likely):])):   # unlikely: the motion turned
            targets = []
            for k in group:
                stays = chain.most_likely_segments(log_obs[k])
                means, covariances = stepwise_targets(gmm, stays)
                if unlikely and holding and not _about_vertical(starts[k][3:7], means[-1, 3:7]):
                    continue
                x = lqt_recursive(starts[k], means, covariances, LAYOUT, dt=self.dt).x
                targets.append((k, stays, means, covariances))
                yield turn_state(x, -k, n)
            for way in (0, -1):
                for k, stays, means, covariances in targets:
                    if way and holding and not _about_vertical(starts[k][3:7], means[-1, 3:7]):
                        continue
                    if _angle(starts[k][3:7], means[-1, 3:7]) > LONG_WAY_FROM and len(stays) > 1:
                        loose, extra = _loosened(means, covariances, stays, way)
                        x = lqt_recursive(starts[k], means, loose, LAYOUT, dt=self.dt, extra_turns=extra).x
                        yield turn_state(x, -k, n)


def start_frame(x: np.ndarray) -> np.ndarray:
    """(7,) the ``START`` frame's pose for an end-effector pose ``x`` (7+,): its position, the
    world's axes (a half-turned hand is the same hand, and up is up from either)."""
    return np.r_[np.asarray(x, float)[:3], 0.0, 0.0, 0.0, 1.0]


def _angle(q0: np.ndarray, q1: np.ndarray) -> float:
    """Rad between two orientations given as (possibly unnormalised) quaternions."""
    c = abs(float(q0 @ q1)) / (np.linalg.norm(q0) * np.linalg.norm(q1))
    return 2.0 * float(np.arccos(min(c, 1.0)))


def _about_vertical(q0: np.ndarray, q1: np.ndarray) -> bool:
    """Whether the turn from orientation ``q0`` to ``q1`` keeps the vertical (within ``TILT_KEPT``)."""
    r0 = Rotation.from_quat(q0 / np.linalg.norm(q0))
    r1 = Rotation.from_quat(q1 / np.linalg.norm(q1))
    up = (r1 * r0.inv()).apply([0.0, 0.0, 1.0])
    return float(up[2]) >= np.cos(TILT_KEPT)


def _loosened(means: np.ndarray, covariances: np.ndarray, stays: list, way: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """LQT targets with the orientation of the stays after the first let free up to the stay
    before the fingers move (the approach; up to the last stay if they never move), and the stays
    from there on ``way`` full turns further (``extra_turns``: -1 for the long way round): the
    hand turns on its way, and holds its orientation down to the grasp or the release (letting
    the turn run into the closing, LQT's lag spun a grasp by up to 125 degrees)."""
    bounds = np.cumsum([0, *(s.duration for s in stays)])
    gaps = means[bounds[:-1], 7]                                 # each stay's finger gap
    acting = [k for k in range(1, len(stays)) if abs(gaps[k] - gaps[0]) > GAP_MOVED]
    held = max(acting[0] - 1, 1) if acting else len(stays) - 1     # the first stay that keeps its orientation
    extra = np.zeros(bounds[-1], dtype=int)
    extra[bounds[held]:] = way
    covariances = np.array(covariances)
    q = LAYOUT.quaternion_slices[0]
    covariances[bounds[1]:bounds[held], q, q] += FREE_ORIENTATION * np.eye(4)
    return covariances, extra


def observed(demo: Demonstration, k: int = 0, n: int = 1) -> np.ndarray:
    """(T, 8) end-effector pose (turned by ``2 pi k / n`` about its z) and commanded finger gap."""
    return np.c_[turn(demo.ee, k, n), demo.gripper_command]


def learn_trajectory(demos: Sequence[Demonstration], *,
                     n_components: int | None = DEFAULT_COMPONENTS, segmentation: str = "time",
                     ee_symmetry: int = 1, seed: int = 0) -> TrajectoryModel:
    """Learn the trajectory model of one skill from its demonstrations (at least three, all with
    the same frames and sample period); ``ee_symmetry`` as in :class:`TrajectoryModel`.
    ``segmentation``: ``"time"`` (equal stretches of time) or ``"hsmm"`` (then EM of the HSMM
    with durations) as in :func:`~skillcell.models.hsmm.fit_tphsmm`; with ``"hsmm"``,
    ``n_components=None`` lets the BIC choose among ``COMPONENT_CHOICES``. EM ends nearer
    held-out demonstrations on most skills but not all, learns 20 times slower, and made Task-1
    no better; the BIC's counts reproduce worse (tools/compare_models.py compares them)."""
    if not demos:
        raise SkillcellError("no demonstrations to learn from")
    skill = demos[0].skill
    if len(demos) < MIN_DEMONSTRATIONS:
        raise SkillcellError(f"skill {skill} has {len(demos)} demonstrations; at least "
                             f"{MIN_DEMONSTRATIONS} are needed to learn it")
    names = tuple(demos[0].frames)
    starts = names == (ROBOT,)
    dt = float(np.median(np.diff(demos[0].t)))
    for d in demos:
        if d.skill != skill:
            raise SkillcellError(f"demonstrations of {d.skill} and {skill} mixed in one skill")
        if tuple(d.frames) != names:
            raise SkillcellError(f"demonstration {d.index} of {skill} has frames {list(d.frames)}, "
                                 f"the first had {list(names)}")
        if not np.allclose(np.diff(d.t), dt, atol=1e-9):
            raise SkillcellError(f"demonstration {d.index} of {skill} is not sampled every {dt} s")
    turns = canonical_turns(demos, ee_symmetry)
    poses = [[d.frames[n] for n in names] + ([start_frame(d.ee[0])] if starts else [])
             for d in demos]
    data = [project(observed(d, k, ee_symmetry), [Frame.from_pose(p, LAYOUT) for p in ps])
            for d, k, ps in zip(demos, turns, poses, strict=True)]
    options = dict(reg_covar=covariance_prior(LAYOUT), seed=seed)
    if segmentation not in ("time", "hsmm") or (n_components is None and segmentation == "time"):
        raise SkillcellError(f"segmentation {segmentation!r} with n_components {n_components}: "
                             "use 'time' with a count, or 'hsmm' with a count or None")
    if n_components is None:
        fit, _ = fit_tphsmm_choosing(data, COMPONENT_CHOICES, LAYOUT, **options)
    else:
        fit = fit_tphsmm(data, n_components, LAYOUT, segmentation=segmentation, **options)
    return TrajectoryModel(skill, fit.model, names + (START,) * starts, dt, ee_symmetry)
