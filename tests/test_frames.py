"""Tests for skillcell.models.frames: poses, quaternion conventions, task-parameter frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from skillcell.models.frames import (
    Frame,
    Layout,
    align_hemisphere,
    canonical_quaternion,
    mean_quaternion,
    normalize_quaternion,
    pose_error,
    pose_from_frame,
    project,
    quaternion_left_matrix,
    rotation_matrix,
    stack_frames,
)

SETTINGS = settings(max_examples=40, deadline=None)

finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
# Quaternion components that are exactly zero often: qw == 0 and ties are the interesting cases.
quat_component = st.one_of(st.just(0.0), st.just(-0.0), st.just(1.0), st.just(-1.0),
                           st.floats(min_value=-1.0, max_value=1.0, allow_nan=False))
raw_quaternion = st.tuples(quat_component, quat_component, quat_component, quat_component).map(
    np.array).filter(lambda q: np.linalg.norm(q) > 1e-3)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)])


def same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float = 1e-10) -> bool:
    """Unit quaternions equal up to sign."""
    return bool(np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol))


def chordal(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(q1) - np.asarray(q2), axis=-1)


# --------------------------------------------------------------------------- poses and frames


@SETTINGS
@given(pos=st.tuples(finite, finite, finite), q=raw_quaternion)
def test_pose_frame_pose_round_trip(pos, q):
    pose = np.concatenate([pos, q])
    layout = Layout.pose_and(1)
    frame = Frame.from_pose(pose, layout)
    back = pose_from_frame(frame, layout)
    q_unit = q / np.linalg.norm(q)
    np.testing.assert_allclose(back[:3], pos, atol=1e-12)
    assert np.isclose(np.linalg.norm(back[3:]), 1.0)
    assert same_rotation(back[3:], q_unit, atol=1e-9)
    assert back[6] >= 0.0  # canonical sign
    np.testing.assert_allclose(back[3:], canonical_quaternion(back[3:]))


def test_pose_from_frame_second_block():
    rng = np.random.default_rng(1)
    layout = Layout(15, (0, 8))
    pose = random_pose(rng)
    frame = Frame.from_pose(pose, layout)
    for block in (0, 1):
        back = pose_from_frame(frame, layout, block)
        np.testing.assert_allclose(back[:3], pose[:3], atol=1e-12)
        assert same_rotation(back[3:], pose[3:], atol=1e-9)


@SETTINGS
@given(q=raw_quaternion, p=raw_quaternion)
def test_quaternion_left_matrix_is_hamilton_product(q, p):
    q = q / np.linalg.norm(q)
    p = p / np.linalg.norm(p)
    ours = quaternion_left_matrix(q) @ p
    ref = (Rotation.from_quat(q) * Rotation.from_quat(p)).as_quat()
    assert np.isclose(np.linalg.norm(ours), 1.0)
    assert same_rotation(ours, ref, atol=1e-9)
    # Compare as rotations too.
    assert Rotation.from_quat(ours).approx_equal(Rotation.from_quat(ref), atol=1e-9)


def test_rotation_matrix_has_eigens_bits():
    """Frames must match what Pinocchio (Eigen) computes from the same quaternion, to the bit."""
    pin = pytest.importorskip("pinocchio")
    q = normalize_quaternion(np.random.default_rng(4).normal(size=(500, 4)))
    q[:3] = [[0.0, 0, 0, 1], [1.0, 0, 0, 0], [0.0, -0.7071067811865476, 0, 0.7071067811865476]]
    eigen = np.array([pin.Quaternion(w, x, y, z).toRotationMatrix() for x, y, z, w in q])
    assert np.array_equal(rotation_matrix(q), eigen)
    assert np.array_equal(rotation_matrix(q[7]), eigen[7])
    assert rotation_matrix(q.reshape(5, 100, 4)).shape == (5, 100, 3, 3)


def test_quaternion_left_matrix_order_and_batch():
    rng = np.random.default_rng(2)
    q = normalize_quaternion(rng.normal(size=(5, 4)))
    p = normalize_quaternion(rng.normal(size=(5, 4)))
    Q = quaternion_left_matrix(q)
    assert Q.shape == (5, 4, 4)
    for i in range(5):
        qp = Q[i] @ p[i]
        assert same_rotation(qp, (Rotation.from_quat(q[i]) * Rotation.from_quat(p[i])).as_quat())
        # q * p != p * q in general: the matrix multiplies on the left.
        assert not same_rotation(qp, (Rotation.from_quat(p[i]) * Rotation.from_quat(q[i])).as_quat(),
                                 atol=1e-6)
        # Q(q) is orthogonal for a unit quaternion and Q(q1 q2) = Q(q1) Q(q2).
        np.testing.assert_allclose(Q[i] @ Q[i].T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(quaternion_left_matrix(Q[i] @ p[i]),
                                   Q[i] @ quaternion_left_matrix(p[i]), atol=1e-12)


@SETTINGS
@given(seed=seeds)
def test_frame_maps_local_pose_to_world_pose(seed):
    """to_world of a local pose composes positions and rotations like scipy does."""
    rng = np.random.default_rng(seed)
    layout = Layout.pose_and(1)
    frame_in_world = random_pose(rng)
    local = np.concatenate([random_pose(rng), [rng.normal()]])
    world = Frame.from_pose(frame_in_world, layout).to_world(local)
    rot = Rotation.from_quat(frame_in_world[3:])
    np.testing.assert_allclose(world[:3], rot.apply(local[:3]) + frame_in_world[:3], atol=1e-12)
    assert same_rotation(world[3:7], (rot * Rotation.from_quat(local[3:7])).as_quat(), atol=1e-9)
    assert world[7] == local[7]  # the gripper is a plain coordinate


@SETTINGS
@given(seed=seeds)
def test_to_world_inverts_to_local(seed):
    rng = np.random.default_rng(seed)
    layout = Layout(16, (0, 9))
    x = rng.normal(size=(6, 16)) * 3.0
    pose_frame = Frame.from_pose(random_pose(rng), layout)
    A = rng.normal(size=(16, 16)) + 4.0 * np.eye(16)  # a general invertible frame
    general = Frame(A, rng.normal(size=16))
    for frame in (pose_frame, general):
        np.testing.assert_allclose(frame.to_world(frame.to_local(x)), x, atol=1e-9)
        np.testing.assert_allclose(frame.to_local(frame.to_world(x)), x, atol=1e-9)
        # The documented convention: x_world = A @ x_local + b.
        np.testing.assert_allclose(frame.to_world(x[0]), frame.A @ x[0] + frame.b, atol=1e-12)


@SETTINGS
@given(seed=seeds)
def test_pose_frame_is_orthogonal_and_inverse_is_exact(seed):
    rng = np.random.default_rng(seed)
    layout = Layout(15, (0, 8))
    q = rng.normal(size=4) * rng.uniform(0.1, 5.0)  # not unit: from_pose normalises
    frame = Frame.from_pose(np.concatenate([rng.normal(size=3), q]), layout)
    A = frame.A
    np.testing.assert_allclose(A @ A.T, np.eye(15), atol=1e-12)
    np.testing.assert_allclose(frame.A_inv, np.linalg.inv(A), atol=1e-12)
    # Plain coordinates untouched, quaternion translation zero.
    assert A[7, 7] == 1.0 and np.all(A[7, np.arange(15) != 7] == 0.0)
    assert np.all(frame.b[3:7] == 0.0) and np.all(frame.b[11:15] == 0.0)
    np.testing.assert_allclose(frame.b[8:11], frame.b[0:3])


def test_general_frame_inverse():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4)) + 3 * np.eye(4)
    frame = Frame(A, np.zeros(4))
    np.testing.assert_allclose(frame.A_inv @ A, np.eye(4), atol=1e-12)
    assert Frame.identity(3).to_local(np.ones(3)).tolist() == [1.0, 1.0, 1.0]


def test_frame_validation():
    with pytest.raises(ValueError):
        Frame(np.eye(3), np.zeros(2))
    with pytest.raises(ValueError):
        Frame(np.ones((3, 2)), np.zeros(3))
    with pytest.raises(ValueError):
        Frame.from_pose(np.zeros(6), Layout.pose_and(0))
    with pytest.raises(ValueError):
        Frame.from_pose(np.zeros(7), Layout.pose_and(0))  # zero quaternion
    with pytest.raises(ValueError):
        normalize_quaternion(np.zeros((2, 4)))


def test_project_and_stack_frames():
    rng = np.random.default_rng(4)
    layout = Layout.pose_and(1)
    frames = [Frame.from_pose(random_pose(rng), layout) for _ in range(3)]
    x = rng.normal(size=(5, 8))
    Z = project(x, frames)
    assert Z.shape == (5, 3, 8)
    for p, f in enumerate(frames):
        np.testing.assert_allclose(Z[:, p], (x - f.b) @ np.linalg.inv(f.A).T, atol=1e-12)
    A, A_inv, b = stack_frames(frames)
    assert A.shape == A_inv.shape == (3, 8, 8) and b.shape == (3, 8)
    np.testing.assert_allclose(A[1], frames[1].A)


# --------------------------------------------------------------------------- quaternion signs


@settings(max_examples=50, deadline=None)
@given(q=raw_quaternion)
def test_canonical_quaternion_is_sign_invariant(q):
    c = canonical_quaternion(q)
    assert np.array_equal(c, canonical_quaternion(-q))
    assert np.array_equal(np.abs(c), np.abs(q))  # it only chooses a sign
    nonzero = c[[3, 0, 1, 2]][c[[3, 0, 1, 2]] != 0.0]
    assert nonzero[0] > 0.0  # qw >= 0, ties broken by the first nonzero of the vector part


@pytest.mark.parametrize("q, expected", [
    ([0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]),
    ([0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0]),
    ([-0.6, 0.8, 0.0, 0.0], [0.6, -0.8, 0.0, 0.0]),
    ([0.0, -0.6, 0.8, 0.0], [0.0, 0.6, -0.8, 0.0]),
    ([0.1, 0.2, 0.3, -0.9], [-0.1, -0.2, -0.3, 0.9]),
])
def test_canonical_quaternion_ties(q, expected):
    np.testing.assert_array_equal(canonical_quaternion(np.array(q)), expected)
    np.testing.assert_array_equal(canonical_quaternion(-np.array(q)), expected)


def test_canonical_quaternion_batch():
    q = np.array([[0, 0, 1.0, 0], [0, 0, -1.0, 0], [0.1, 0, 0, -0.9]])
    out = canonical_quaternion(q)
    np.testing.assert_array_equal(out, [[0, 0, 1.0, 0], [0, 0, 1.0, 0], [-0.1, 0, 0, 0.9]])


def test_mean_quaternion_is_sign_invariant():
    rng = np.random.default_rng(5)
    centre = normalize_quaternion(rng.normal(size=4))
    noisy = (Rotation.from_quat(centre) * Rotation.from_rotvec(rng.normal(size=(50, 3)) * 0.05)).as_quat()
    signs = rng.choice([-1.0, 1.0], size=(50, 1))
    m = mean_quaternion(noisy * signs)
    np.testing.assert_allclose(m, mean_quaternion(noisy), atol=1e-12)
    assert same_rotation(m, centre, atol=0.03)
    assert m[3] >= 0.0


@SETTINGS
@given(seed=seeds)
def test_align_hemisphere_makes_sign_copies_consistent(seed):
    rng = np.random.default_rng(seed)
    layout = Layout.pose_and(1)
    centre = Rotation.random(random_state=rng.integers(2**31))
    q = (centre * Rotation.from_rotvec(rng.normal(size=(20, 3)) * 0.3)).as_quat()
    q = np.concatenate([q, -q])  # every rotation twice, once with each sign
    x = np.concatenate([rng.normal(size=(40, 3)), q, rng.normal(size=(40, 1))], axis=1)
    shuffled = x * np.where(rng.random((40, 1)) < 0.5, layout.quaternion_flip(0), 1.0)
    out = align_hemisphere(x, layout)
    # the q and -q copies coincide, positions and gripper untouched, only signs changed
    np.testing.assert_array_equal(out[:20, 3:7], out[20:, 3:7])
    np.testing.assert_array_equal(out[:, :3], x[:, :3])
    np.testing.assert_array_equal(out[:, 7], x[:, 7])
    np.testing.assert_array_equal(np.abs(out), np.abs(x))
    # one hemisphere: all pairwise dot products positive (the spread is well under 90 degrees)
    qa = out[:, 3:7]
    assert np.all(qa @ qa.T > 0.0)
    # the output does not depend on the signs of the input
    np.testing.assert_array_equal(align_hemisphere(shuffled, layout), out)
    # the input is not modified
    assert np.array_equal(np.abs(x[:, 3:7]), np.abs(q)) and np.array_equal(x[20:, 3:7], -q[:20])


def test_align_hemisphere_with_reference_and_two_blocks():
    rng = np.random.default_rng(6)
    layout = Layout(14, (0, 7))
    x = rng.normal(size=(30, 14))
    ref = np.zeros(14)
    ref[6] = 1.0    # block 0 towards qw > 0
    ref[10] = -1.0  # block 1 towards qx < 0
    out = align_hemisphere(x, layout, reference=ref)
    assert np.all(out[:, 6] >= 0.0)
    assert np.all(out[:, 10] <= 0.0)
    np.testing.assert_array_equal(np.abs(out), np.abs(x))


def test_yaw_sweep_across_pi_is_contiguous_after_alignment():
    yaw = np.concatenate([np.linspace(np.pi - 0.2, np.pi, 21), np.linspace(-np.pi, -np.pi + 0.2, 21)])
    q = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    layout = Layout.pose_and(0)
    x = np.concatenate([np.zeros((len(yaw), 3)), q], axis=1)
    raw = x[:, 3:7]
    # Without alignment the sweep jumps to the antipode at +-pi (the test is not vacuous).
    assert chordal(raw[:, None], raw[None]).max() > 1.9
    aligned = align_hemisphere(x, layout)[:, 3:7]
    # Each still the same rotation as its yaw.
    for qa, y in zip(aligned, yaw, strict=True):
        assert same_rotation(qa, Rotation.from_euler("z", y).as_quat(), atol=1e-12)
    # The yaw span is 0.4 rad at most, i.e. a chordal distance of 2 sin(0.4 / 4).
    assert chordal(aligned[:, None], aligned[None]).max() <= 2 * np.sin(0.1) + 1e-9
    # Neighbours in yaw (wrapping through pi) are close.
    order = np.argsort(np.mod(yaw, 2 * np.pi))
    steps = chordal(aligned[order][1:], aligned[order][:-1])
    assert steps.max() < 0.011


# --------------------------------------------------------------------------- layouts


@pytest.mark.parametrize("dim, starts", [
    (14, (0, 3)),     # overlap
    (14, (0, 6)),     # overlap by one
    (14, (7, 7)),     # the same block twice
    (7, (1,)),        # runs past the end
    (6, (0,)),        # too short for a pose
    (8, (-1,)),       # negative start
])
def test_layout_rejects_bad_pose_blocks(dim, starts):
    with pytest.raises(ValueError):
        Layout(dim, starts)


def test_layout_accessors():
    layout = Layout(16, (0, 9))
    assert layout.position_slices == (slice(0, 3), slice(9, 12))
    assert layout.quaternion_slices == (slice(3, 7), slice(12, 16))
    flip = layout.quaternion_flip(1)
    assert np.all(flip[12:16] == -1.0) and np.all(np.delete(flip, range(12, 16)) == 1.0)
    assert Layout.from_dict(layout.to_dict()) == layout
    assert Layout.pose_and(1) == Layout(8, (0,))
    assert Layout.euclidean(3).pose_starts == ()
    assert Layout(14, (0, 7)).dim == 14  # adjacent blocks are fine


def test_a_pose_frame_needs_a_layout_with_poses():
    with pytest.raises(ValueError, match="without pose blocks"):
        Frame.from_pose(np.r_[0.0, 0, 0, 0, 0, 0, 1], Layout.euclidean(7))


def test_pose_error_across_the_yaw_wrap_the_double_cover_and_an_unscaled_quaternion():
    a = np.r_[0.1, 0.2, 0.3, Rotation.from_euler("z", 179, degrees=True).as_quat()]
    b = np.r_[0.1, 0.2, 0.33, Rotation.from_euler("z", -179, degrees=True).as_quat()]
    assert pose_error(a, b) == pytest.approx((3.0, 2.0))          # cm, degrees
    assert pose_error(np.r_[a[:3], -3 * a[3:]], b) == pytest.approx((3.0, 2.0))
    assert pose_error(b, np.r_[b[:3], -b[3:]]) == pytest.approx((0.0, 0.0), abs=1e-6)
