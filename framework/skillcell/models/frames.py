"""Poses, quaternions and task parameters (frames).

Conventions (one for the whole project):

- A pose is ``[x, y, z, qx, qy, qz, qw]``: metres and a unit quaternion, scalar last (as scipy,
  Pinocchio's ``coeffs`` and PyBullet). ``frame_in_world`` is the pose of a frame in the world.
- A state vector is described by a :class:`Layout`: which 7-D blocks of it are poses; every other
  dimension (gripper opening, ...) is a plain coordinate that frames leave unchanged.
- A task parameter is a :class:`Frame` ``(A, b)`` mapping frame coordinates to world coordinates,
  ``x_world = A @ x_local + b``. From a pose, ``A = blockdiag(R, Q(q))`` on every pose block and the
  identity elsewhere, ``b = [t, 0, 0, 0, 0]`` on every pose block, where ``Q(q)`` is the matrix of
  left quaternion multiplication: ``q_world = q_frame * q_local = Q(q_frame) @ q_local``. Both
  positions and quaternions thus transform linearly, as in Calinon's TP-GMM tutorial.
- ``q`` and ``-q`` are the same rotation. Quaternions are put on one hemisphere before they are
  compared, averaged or fitted (:func:`align_hemisphere`), and a single quaternion is given the
  canonical sign ``qw >= 0`` (:func:`canonical_quaternion`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

POSE_DIM = 7


@dataclass(frozen=True)
class Layout:
    """Which dimensions of a state vector are poses.

    Parameters
    ----------
    dim : length of the state vector.
    pose_starts : index of the first coordinate of each 7-D pose block ``[x,y,z,qx,qy,qz,qw]``.
    """

    dim: int
    pose_starts: tuple[int, ...] = (0,)

    def __post_init__(self) -> None:
        taken = np.zeros(self.dim, dtype=int)
        for s in self.pose_starts:
            if s < 0 or s + POSE_DIM > self.dim:
                raise ValueError(f"pose block at {s} does not fit in a state of dimension {self.dim}")
            taken[s:s + POSE_DIM] += 1
        if np.any(taken > 1):
            raise ValueError(f"pose blocks {self.pose_starts} overlap")

    @classmethod
    def euclidean(cls, dim: int) -> Layout:
        """A state with no pose block (frames must then be given as explicit ``(A, b)``)."""
        return cls(dim, ())

    @classmethod
    def pose_and(cls, extra: int = 0) -> Layout:
        """A pose followed by ``extra`` plain dimensions (``extra=1``: pose and gripper)."""
        return cls(POSE_DIM + extra, (0,))

    @cached_property
    def position_slices(self) -> tuple[slice, ...]:
        return tuple(slice(s, s + 3) for s in self.pose_starts)

    @cached_property
    def quaternion_slices(self) -> tuple[slice, ...]:
        return tuple(slice(s + 3, s + 7) for s in self.pose_starts)

    def quaternion_flip(self, block: int) -> np.ndarray:
        """Diagonal ``s`` (dim,) of the map ``q -> -q`` on quaternion block ``block``."""
        return self._flips[block][0]

    def quaternion_flip_outer(self, block: int) -> np.ndarray:
        """``s s^T`` (dim, dim): how that map changes a covariance or precision, elementwise."""
        return self._flips[block][1]

    @cached_property
    def _flips(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        out = []
        for qs in self.quaternion_slices:
            d = np.ones(self.dim)
            d[qs] = -1.0
            d.flags.writeable = False
            outer = np.outer(d, d)
            outer.flags.writeable = False
            out.append((d, outer))
        return tuple(out)

    def to_dict(self) -> dict:
        return {"dim": self.dim, "pose_starts": list(self.pose_starts)}

    @classmethod
    def from_dict(cls, d: dict) -> Layout:
        return cls(int(d["dim"]), tuple(int(s) for s in d["pose_starts"]))


@dataclass(frozen=True, eq=False)
class Frame:
    """A task parameter: ``x_world = A @ x_local + b``.

    ``A`` is ``(D, D)`` and must be invertible (not necessarily orthogonal); ``b`` is ``(D,)``.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        b = np.asarray(self.b, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or b.shape != (A.shape[0],):
            raise ValueError(f"a frame needs A (D, D) and b (D,), got {A.shape} and {b.shape}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)

    @cached_property
    def A_inv(self) -> np.ndarray:
        """``(D, D)`` inverse of ``A``."""
        return np.linalg.inv(self.A)

    @classmethod
    def identity(cls, dim: int) -> Frame:
        return cls(np.eye(dim), np.zeros(dim))

    @classmethod
    def from_pose(cls, frame_in_world: np.ndarray, layout: Layout) -> Frame:
        """The task parameter of a frame whose pose in the world is ``frame_in_world`` (7,)."""
        pose = np.asarray(frame_in_world, dtype=float)
        if pose.shape != (POSE_DIM,):
            raise ValueError(f"a pose is [x,y,z,qx,qy,qz,qw], got shape {pose.shape}")
        A, b = pose_frames(pose[None], layout)
        frame = cls(A[0], b[0])
        # A pose frame is orthogonal: its inverse is its transpose, no factorisation needed.
        frame.__dict__["A_inv"] = A[0].T.copy()
        return frame

    def to_local(self, x_world: np.ndarray) -> np.ndarray:
        """``(..., D)`` world coordinates to this frame's coordinates."""
        return (np.asarray(x_world) - self.b) @ self.A_inv.T

    def to_world(self, x_local: np.ndarray) -> np.ndarray:
        """``(..., D)`` this frame's coordinates to world coordinates."""
        return np.asarray(x_local) @ self.A.T + self.b


def pose_from_frame(frame: Frame, layout: Layout, block: int = 0) -> np.ndarray:
    """The pose ``(7,)`` of a frame built by :meth:`Frame.from_pose` (canonical quaternion sign)."""
    pos = layout.position_slices[block]
    R = frame.A[pos, pos]
    q = Rotation.from_matrix(R).as_quat()
    return np.concatenate([frame.b[pos], canonical_quaternion(q)])


def pose_frames(poses: np.ndarray, layout: Layout, rotations: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The task parameters ``A`` (N, D, D), ``b`` (N, D) of frames whose poses in the world are
    ``poses`` (N, 7) (as :meth:`Frame.from_pose`, for many at once): each position block of the
    layout turned by the frame's rotation and moved to its origin, each quaternion block
    multiplied by its quaternion from the left. ``rotations``: :func:`pose_rotations` of
    ``poses`` if already known (the same poses in several layouts)."""
    if not layout.pose_starts:
        raise ValueError("a layout without pose blocks takes no pose frames; give (A, b)")
    poses = np.asarray(poses, dtype=float)
    R, Q = pose_rotations(poses) if rotations is None else rotations
    A = np.eye(layout.dim) * np.ones((len(poses), 1, 1))
    b = np.zeros((len(poses), layout.dim))
    for pos, quat in zip(layout.position_slices, layout.quaternion_slices, strict=True):
        A[:, pos, pos] = R
        A[:, quat, quat] = Q
        b[:, pos] = poses[:, :3]
    return A, b


def pose_rotations(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation matrices (N, 3, 3) and left quaternion matrices (N, 4, 4) of poses (N, 7)."""
    q = normalize_quaternion(np.asarray(poses, dtype=float)[:, 3:])
    return rotation_matrix(q), quaternion_left_matrix(q)


def _rotation_mixing() -> tuple[np.ndarray, np.ndarray]:
    """Eigen's ``toRotationMatrix`` as ``R = one + t @ mix`` (row-major (9,)) for ``t = 2 q q^T``
    flattened (16,) (x, y, z, w): each entry is ``t[a] + t[b]`` or ``t[a] - t[b]``, a diagonal
    one ``1 - (t[a] + t[b])``; the other products enter with weight 0, which leaves every
    sum exact, so the bits are Eigen's."""
    a = [5, 1, 2, 1, 0, 6, 2, 6, 0]        # yy xy xz xy xx yz xz yz xx
    b = [10, 11, 7, 11, 10, 3, 7, 3, 5]    # zz wz wy wz zz wx wy wx yy
    sign = [1, -1, 1, 1, 1, -1, -1, 1, 1]
    mix = np.zeros((16, 9))
    for j in range(9):
        outside = -1.0 if j in (0, 4, 8) else 1.0
        mix[a[j], j] += outside
        mix[b[j], j] += outside * sign[j]
    return np.eye(3).ravel(), mix


_R_ONE, _R_MIX = _rotation_mixing()


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of unit quaternions ``(..., 4)`` (x, y, z, w), computed
    as Eigen's ``toRotationMatrix`` does, to the bit (``2 a b`` is exact whichever factor is
    doubled)."""
    q = np.asarray(q, dtype=float)
    t = ((2 * q)[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (_R_ONE + t @ _R_MIX).reshape(q.shape[:-1] + (3, 3))


def stack_frames(frames: Sequence[Frame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, A_inv, b)`` of ``P`` frames as arrays ``(P, D, D)``, ``(P, D, D)``, ``(P, D)``."""
    return (np.array([f.A for f in frames]), np.array([f.A_inv for f in frames]),
            np.array([f.b for f in frames]))


def normalize_quaternion(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions scaled to unit norm; a zero quaternion is an error."""
    q = np.asarray(q, dtype=float)
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    if (n < 1e-12).any():
        raise ValueError("a quaternion of zero norm is no rotation")
    return q / n


def canonical_quaternion(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions with the sign that makes ``qw >= 0`` (ties: first nonzero > 0)."""
    q = np.array(q, dtype=float)
    key = q[..., 3].copy()
    if (key == 0.0).any():
        for i in range(3):  # tie-break on the vector part when qw == 0
            key = np.where(key == 0.0, q[..., i], key)
    return np.where((key < 0)[..., None], -q, q)


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(cm, degrees) between two poses (7,); ``a``'s quaternion need not be unit."""
    turn = Rotation.from_quat(a[3:] / np.linalg.norm(a[3:])).inv() * Rotation.from_quat(b[3:])
    return 100 * float(np.linalg.norm(a[:3] - b[:3])), float(np.degrees(turn.magnitude()))


_LEFT_INDEX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_LEFT_SIGN = np.array([[1.0, -1, 1, 1], [1, 1, -1, 1], [-1, 1, 1, 1], [-1, -1, -1, 1]])


def quaternion_left_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` matrix ``Q(q)`` with ``Q(q) @ p == q * p`` (Hamilton product, scalar last).

    Rows: ``[w, -z, y, x]``, ``[z, w, -x, y]``, ``[-y, x, w, z]``, ``[-x, -y, -z, w]``.
    """
    return np.asarray(q, dtype=float)[..., _LEFT_INDEX] * _LEFT_SIGN


def mean_quaternion(q: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Sign-invariant weighted mean ``(4,)`` of quaternions ``(N, 4)`` (Markley's eigenvector)."""
    q = np.asarray(q, dtype=float)
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=float)
    M = (q * w[:, None]).T @ q
    _, vecs = np.linalg.eigh(M)
    return canonical_quaternion(vecs[:, -1])


def align_hemisphere(x: np.ndarray, layout: Layout, reference: np.ndarray | None = None) -> np.ndarray:
    """Flip the quaternion blocks of samples ``x`` (N, D) onto one hemisphere.

    Each block is flipped to have a non-negative dot product with ``reference`` (D,) if given,
    else with the sign-invariant mean of that block, so ``q`` and ``-q`` in the input give the
    same output and a yaw sweep across +-pi stays contiguous.
    """
    x = np.array(x, dtype=float)
    for qs in layout.quaternion_slices:
        ref = mean_quaternion(x[:, qs]) if reference is None else reference[qs]
        flip = x[:, qs] @ ref < 0
        x[flip, qs] *= -1.0
    return x


def project(x_world: np.ndarray, frames: list[Frame]) -> np.ndarray:
    """Express samples ``x_world`` (N, D) in each of ``P`` fixed frames: ``(N, P, D)``.

    Quaternion signs are left as they come; a model fit puts each frame's data on one hemisphere.
    """
    return np.stack([f.to_local(x_world) for f in frames], axis=1)
