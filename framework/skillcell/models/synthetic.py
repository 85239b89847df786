"""Seeded synthetic demonstrations of a generic three-frame skill, for tests and benchmarks.

The skill moves an end-effector (pose and gripper opening) from a *start* frame, through an
approach point above an *object* frame, down to it, closes the gripper and carries on to a point
above a *target* frame, where it settles. Via-points are fixed in their frames; positions follow minimum-jerk
segments between them, orientations slerp, the gripper moves linearly. Frames are placed at
random on a table (random position and yaw), so the demonstrations differ only through their
task parameters and a little noise: a TP-HSMM should explain them well.

:func:`separated_mixture` draws samples of a known TP-GMM with well separated clusters, on which
EM's initialisation decides which optimum it reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from skillcell.models.frames import Frame, Layout, project
from skillcell.models.tpgmm import TPGMM

LAYOUT = Layout.pose_and(1)  # [x, y, z, qx, qy, qz, qw, gripper]
GRIPPER_OPEN, GRIPPER_CLOSED = 0.08, 0.0   # metres between the fingers
_DOWN = Rotation.from_euler("x", np.pi)     # tool z-axis pointing down onto the table

# (phase in [0, 1], frame index, position in that frame, gripper opening)
_VIA_POINTS = [
    (0.00, 0, (0.0, 0.0, 0.0), GRIPPER_OPEN),
    (0.35, 1, (0.0, 0.0, 0.12), GRIPPER_OPEN),
    (0.55, 1, (0.0, 0.0, 0.01), GRIPPER_OPEN),
    (0.70, 1, (0.0, 0.0, 0.01), GRIPPER_CLOSED),
    (0.90, 2, (0.0, 0.0, 0.15), GRIPPER_CLOSED),
    (1.00, 2, (0.0, 0.0, 0.15), GRIPPER_CLOSED),  # settle before the demonstration ends
]


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: ``x`` (T, 8) world states, its frames' poses (P, 7), and its frames."""

    x: np.ndarray
    frame_poses: np.ndarray
    frames: list[Frame]

    def local(self) -> np.ndarray:
        """``(T, P, 8)`` the states seen from each frame."""
        return project(self.x, self.frames)


def random_frame_poses(rng: np.random.Generator) -> np.ndarray:
    """Poses (3, 7) of start, object and target frames: start above the table, the others on it."""
    start = np.r_[rng.uniform([0.25, -0.15, 0.35], [0.40, 0.15, 0.50]),
                  (_DOWN * Rotation.from_euler("z", rng.uniform(-0.3, 0.3))).as_quat()]
    poses = [start]
    for lo, hi in (([0.35, -0.45, 0.0], [0.65, -0.05, 0.0]), ([0.35, 0.05, 0.0], [0.65, 0.45, 0.0])):
        yaw = rng.uniform(-np.pi, np.pi)
        poses.append(np.r_[rng.uniform(lo, hi), Rotation.from_euler("z", yaw).as_quat()])
    return np.array(poses)


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def demonstrate(frame_poses: np.ndarray, n_steps: int, rng: np.random.Generator,
                noise: float = 1e-3) -> Demonstration:
    """A demonstration of ``n_steps`` for given frame poses (3, 7); ``noise`` in metres."""
    frames = [Frame.from_pose(p, LAYOUT) for p in frame_poses]
    phases = np.array([v[0] for v in _VIA_POINTS])
    positions, rotations, grippers = [], [], []
    for _, f, local, grip in _VIA_POINTS:
        pose = frame_poses[f]
        rot = Rotation.from_quat(pose[3:])
        positions.append(pose[:3] + rot.apply(local))
        rotations.append(rot if f == 0 else rot * _DOWN)
        grippers.append(grip)
    positions = np.array(positions)
    s = np.linspace(0.0, 1.0, n_steps)
    seg = np.clip(np.searchsorted(phases, s, side="right") - 1, 0, len(phases) - 2)
    u = _min_jerk((s - phases[seg]) / (phases[seg + 1] - phases[seg]))
    pos = positions[seg] + u[:, None] * (positions[seg + 1] - positions[seg])
    quat = Slerp(phases, Rotation.concatenate(rotations))(
        phases[seg] + u * (phases[seg + 1] - phases[seg])).as_quat()
    grip = np.interp(s, phases, grippers)
    x = np.column_stack([pos, quat, grip])
    x[:, :3] += rng.normal(0.0, noise, (n_steps, 3))
    x[:, 7] += rng.normal(0.0, noise, n_steps)
    return Demonstration(x, frame_poses, frames)


def demonstrations(n_demos: int, n_steps: int, seed: int, noise: float = 1e-3) -> list[Demonstration]:
    """``n_demos`` demonstrations of ``n_steps`` each, with random frames, from ``seed``."""
    rng = np.random.default_rng(seed)
    return [demonstrate(random_frame_poses(rng), n_steps, rng, noise) for _ in range(n_demos)]


@dataclass(frozen=True)
class MixtureProblem:
    """Samples ``Z`` (N, P, D) of a known Euclidean TP-GMM ``model``, with the component
    ``labels`` (N,) that drew each."""

    Z: np.ndarray
    labels: np.ndarray
    model: TPGMM


def separated_mixture(seed: int, n_components: int = 8, n_frames: int = 2, dim: int = 3,
                      n_samples: int = 300, spread: float = 8.0) -> MixtureProblem:
    """A TP-GMM problem with well separated clusters: means ``N(0, spread^2)`` in every frame,
    covariances of unit order (so most pairs of clusters are several standard deviations apart),
    weights from a Dirichlet(2); a sample draws its coordinates in each frame independently."""
    rng = np.random.default_rng(seed)
    k, p, d = n_components, n_frames, dim
    weights = rng.dirichlet(np.full(k, 2.0))
    means = rng.normal(0.0, spread, (k, p, d))
    m = rng.normal(size=(k, p, d, d))
    covariances = m @ np.swapaxes(m, -1, -2) / d + 0.2 * np.eye(d)
    labels = rng.choice(k, n_samples, p=weights)
    noise = rng.standard_normal((n_samples, p, d))
    Z = means[labels] + np.einsum("npij,npj->npi", np.linalg.cholesky(covariances)[labels], noise)
    return MixtureProblem(Z, labels, TPGMM(weights, means, covariances, Layout.euclidean(d)))
