"""A skill's trajectory model (paper eq. 2): a TP-HSMM over the end-effector pose and the
commanded finger gap, ``x = [x, y, z, qx, qy, qz, qw, gap]`` (m; commanded, since fingers closed
on an object stop short of it), in the task-parameter frames every demonstration
records (the robot base, each object involved, each free target), learned only from recordings.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.demonstrations import Demonstration
from skillcell.errors import SkillcellError
from skillcell.models.frames import Frame, Layout, project
from skillcell.models.hsmm import TPHSMM, fit_tphsmm
from skillcell.models.lqt import lqt_recursive, stepwise_targets

LAYOUT = Layout.pose_and(1)   # end-effector pose and finger gap, D = 8
MIN_DEMONSTRATIONS = 3
DEFAULT_COMPONENTS = 8


@dataclass(frozen=True)
class TrajectoryModel:
    """The TP-HSMM of a skill, the names of its frames in the order it takes them, and the
    sample period (s) of the demonstrations it was learned from."""

    skill: str
    model: TPHSMM
    frames: tuple[str, ...]
    dt: float

    def frames_at(self, poses: Mapping[str, np.ndarray]) -> list[Frame]:
        """The task parameters for frame poses ``name -> (7,)`` (world)."""
        missing = [n for n in self.frames if n not in poses]
        if missing:
            raise SkillcellError(f"skill {self.skill} needs the poses of frames {', '.join(missing)}")
        return [Frame.from_pose(poses[n], LAYOUT) for n in self.frames]

    def retrieve(self, x_now: np.ndarray, poses: Mapping[str, np.ndarray]) -> np.ndarray:
        """A reference (T, 8) from the current end-effector pose and gap ``x_now`` (8,) on: the most
        likely stays of the TP-HSMM in these frames, tracked by LQT, one row per ``dt``."""
        frames = self.frames_at(poses)
        gmm, stays = self.model.future_segments(x_now, frames)
        means, covariances = stepwise_targets(gmm, stays)
        return lqt_recursive(x_now, means, covariances, LAYOUT, dt=self.dt).x


def observed(demo: Demonstration) -> np.ndarray:
    """(T, 8) end-effector pose and commanded finger gap of a demonstration."""
    return np.c_[demo.ee, demo.gripper_command]


def learn_trajectory(demos: Sequence[Demonstration], *, n_components: int = DEFAULT_COMPONENTS,
                     seed: int = 0) -> TrajectoryModel:
    """Learn the trajectory model of one skill from its demonstrations (at least three, all with
    the same frames and sample period)."""
    if not demos:
        raise SkillcellError("no demonstrations to learn from")
    skill = demos[0].skill
    if len(demos) < MIN_DEMONSTRATIONS:
        raise SkillcellError(f"skill {skill} has {len(demos)} demonstrations; at least "
                             f"{MIN_DEMONSTRATIONS} are needed to learn it")
    names = tuple(demos[0].frames)
    dt = float(np.median(np.diff(demos[0].t)))
    for d in demos:
        if d.skill != skill:
            raise SkillcellError(f"demonstrations of {d.skill} and {skill} mixed in one skill")
        if tuple(d.frames) != names:
            raise SkillcellError(f"demonstration {d.index} of {skill} has frames {list(d.frames)}, "
                                 f"the first had {list(names)}")
        if not np.allclose(np.diff(d.t), dt, atol=1e-9):
            raise SkillcellError(f"demonstration {d.index} of {skill} is not sampled every {dt} s")
    data = [project(observed(d), [Frame.from_pose(d.frames[n], LAYOUT) for n in names]) for d in demos]
    fit = fit_tphsmm(data, n_components, LAYOUT, seed=seed)
    return TrajectoryModel(skill, fit.model, names, dt)
