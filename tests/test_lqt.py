"""Tests of :mod:`skillcell.models.lqt`: the tangent-space chart of orientations, the batch and
recursive linear-quadratic trackers (which must agree), how closely a trajectory follows a
Gaussian as its precision grows, and the double-integrator dynamics of the result.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from skillcell.models.frames import Layout
from skillcell.models.gmm import GMM
from skillcell.models.hsmm import Segment
from skillcell.models.lqt import (
    LQTResult,
    TangentSpace,
    double_integrator,
    lqt_batch,
    lqt_recursive,
    stepwise_targets,
)

# A small control cost: the tracker follows its targets closely (the default favours smoothness).
SHARP = 1e-4

SETTINGS = settings(max_examples=20, deadline=None)
POSE_GRIPPER = Layout.pose_and(1)            # [x, y, z, qx, qy, qz, qw, gripper]
TWO_POSES = Layout(16, (1, 9))               # plain, pose, plain x1, pose
QUAT = slice(3, 7)
SOLVERS = [lqt_batch, lqt_recursive]


def hamilton(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Quaternion product ``p * q`` (scalar last), written out independently of the package."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw,
                     pw * qw - px * qx - py * qy - pz * qz])


def quat_exp(r: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation vector ``r`` (3,)."""
    a = np.linalg.norm(r)
    if a == 0:
        return np.array([0.0, 0, 0, 1])
    return np.concatenate([np.sin(a / 2) * r / a, [np.cos(a / 2)]])


def random_spd(rng: np.random.Generator, n: int, d: int, lo: float = 1e-3, hi: float = 1.0):
    """``(n, d, d)`` random covariances with eigenvalues in ``[lo, hi]``."""
    q, _ = np.linalg.qr(rng.standard_normal((n, d, d)))
    ev = np.exp(rng.uniform(np.log(lo), np.log(hi), (n, d)))
    return (q * ev[:, None, :]) @ np.swapaxes(q, -1, -2)


def random_quaternions_near(rng: np.random.Generator, q_ref: np.ndarray, n: int,
                            max_angle: float = 2.0) -> np.ndarray:
    """``(n, 4)`` unit quaternions at most ``max_angle`` rad from ``q_ref``, with random signs."""
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    r = axis * rng.uniform(0, max_angle, (n, 1))
    q = np.array([hamilton(q_ref, quat_exp(ri)) for ri in r])
    return q * rng.choice([-1.0, 1.0], (n, 1))


def random_states(rng: np.random.Generator, layout: Layout, n: int, q_refs=None, max_angle=2.0):
    """``(n, D)`` states; each quaternion block near the matching ``q_refs`` row (or anywhere)."""
    x = rng.standard_normal((n, layout.dim))
    for b, qs in enumerate(layout.quaternion_slices):
        ref = Rotation.random(random_state=rng).as_quat() if q_refs is None else q_refs[b]
        x[:, qs] = random_quaternions_near(rng, ref, n, max_angle)
    return x


def angle_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) between quaternions ``(..., 4)``, sign-invariant."""
    dots = np.abs(np.sum(q1 * q2, axis=-1)) / (np.linalg.norm(q1, axis=-1) * np.linalg.norm(q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))


def tracking_problem(rng: np.random.Generator, layout: Layout, T: int):
    """A start state and ``T`` random target Gaussians near its orientation."""
    x0 = random_states(rng, layout, 1)[0]
    q_refs = [x0[qs] for qs in layout.quaternion_slices]
    means = random_states(rng, layout, T, q_refs=q_refs, max_angle=1.5)
    return x0, means, random_spd(rng, T, layout.dim)


# --- TangentSpace -------------------------------------------------------------------------------

def test_tangent_space_at_normalises_the_reference_and_drops_one_dimension_per_pose():
    x = np.array([1.0, 2, 3, 0, 0, 2.0, 2.0, 0.04])  # quaternion of norm 2*sqrt(2)
    chart = TangentSpace.at(x, POSE_GRIPPER)
    np.testing.assert_allclose(chart.q_refs, [[0, 0, np.sqrt(0.5), np.sqrt(0.5)]])
    assert chart.dim == 7
    assert TangentSpace.at(random_states(np.random.default_rng(0), TWO_POSES, 1)[0], TWO_POSES).dim == 14
    assert TangentSpace.at(np.zeros(3), Layout.euclidean(3)).dim == 3


def test_tangent_coordinates_are_rotation_vectors_about_the_reference():
    q_ref = Rotation.from_euler("z", 30, degrees=True).as_quat()
    chart = TangentSpace(POSE_GRIPPER, q_ref[None])
    q = Rotation.from_euler("z", 75, degrees=True).as_quat()
    y = chart.to_tangent(np.concatenate([[1.0, 2, 3], q, [0.05]]))
    np.testing.assert_allclose(y, [[1, 2, 3, 0, 0, np.radians(45), 0.05]], atol=1e-12)
    y_neg = chart.to_tangent(np.concatenate([[1.0, 2, 3], -q, [0.05]]))  # -q: same rotation
    np.testing.assert_allclose(y_neg, y, atol=1e-12)


@pytest.mark.parametrize("layout", [POSE_GRIPPER, TWO_POSES, Layout.euclidean(4)], ids=str)
@given(seed=st.integers(0, 2 ** 32 - 1))
@SETTINGS
def test_tangent_round_trip(layout, seed):
    rng = np.random.default_rng(seed)
    refs = random_states(rng, layout, 1)[0]
    chart = TangentSpace.at(refs, layout)
    x = random_states(rng, layout, 6, q_refs=chart.q_refs, max_angle=3.0)
    x_back = chart.from_tangent(chart.to_tangent(x))
    for qs in layout.quaternion_slices:
        np.testing.assert_allclose(np.linalg.norm(x_back[:, qs], axis=1), 1.0, atol=1e-12)
        sign = np.sign(np.sum(x_back[:, qs] * x[:, qs], axis=1))
        x[:, qs] *= sign[:, None]
    np.testing.assert_allclose(x_back, x, atol=1e-10)
    y = chart.to_tangent(x)
    np.testing.assert_allclose(chart.to_tangent(chart.from_tangent(y)), y, atol=1e-10)


@pytest.mark.parametrize("layout", [POSE_GRIPPER, TWO_POSES], ids=str)
@given(seed=st.integers(0, 2 ** 32 - 1))
@SETTINGS
def test_jacobian_matches_finite_differences_along_tangent_perturbations(layout, seed):
    rng = np.random.default_rng(seed)
    chart = TangentSpace.at(random_states(rng, layout, 1)[0], layout)
    x = random_states(rng, layout, 1, q_refs=chart.q_refs, max_angle=2.5)[0]  # either hemisphere
    H = chart.jacobian(x[None])[0]
    assert H.shape == (chart.dim, layout.dim)
    eps = 1e-6
    n_quat = 0
    for qs in layout.quaternion_slices:
        q = x[qs]
        np.testing.assert_allclose(H[:, qs] @ q, 0.0, atol=1e-12)  # the norm direction is ignored
        for i in range(3):
            e = np.eye(3)[i]
            # the curve q * exp(s e_i) through q: derivative q * [e_i / 2, 0]
            dq = hamilton(q, np.concatenate([e / 2, [0.0]]))
            plus, minus = x.copy(), x.copy()
            plus[qs] = hamilton(q, quat_exp(eps * e))
            minus[qs] = hamilton(q, quat_exp(-eps * e))
            fd = (chart.to_tangent(plus) - chart.to_tangent(minus))[0] / (2 * eps)
            np.testing.assert_allclose(H[:, qs] @ dq, fd, atol=1e-6)
            n_quat += 1
    # plain coordinates (positions, gripper) map to themselves
    plain = np.ones(layout.dim, dtype=bool)
    for qs in layout.quaternion_slices:
        plain[qs] = False
    for j in np.flatnonzero(plain):
        dx = np.eye(layout.dim)[j] * eps
        fd = (chart.to_tangent(x + dx) - chart.to_tangent(x - dx))[0] / (2 * eps)
        np.testing.assert_allclose(H[:, j], fd, atol=1e-8)
    # and with all of that, H is the full derivative of the (normalising) chart in raw coordinates
    delta = rng.standard_normal(layout.dim)
    fd = (chart.to_tangent(x + eps * delta) - chart.to_tangent(x - eps * delta))[0] / (2 * eps)
    np.testing.assert_allclose(H @ delta, fd, atol=1e-5)
    assert n_quat == 3 * len(layout.pose_starts)


@given(seed=st.integers(0, 2 ** 32 - 1))
@SETTINGS
def test_tangent_gaussians_do_not_depend_on_the_quaternion_sign_of_a_mean(seed):
    rng = np.random.default_rng(seed)
    chart = TangentSpace.at(random_states(rng, POSE_GRIPPER, 1)[0], POSE_GRIPPER)
    means = random_states(rng, POSE_GRIPPER, 4, q_refs=chart.q_refs, max_angle=2.0)
    covs = random_spd(rng, 4, 8)
    flip = POSE_GRIPPER.quaternion_flip(0)
    # N(-q, S C S) is the same distribution over rotations as N(q, C), with S the sign flip
    mu_a, prec_a = chart.gaussians(means, covs)
    mu_b, prec_b = chart.gaussians(means * flip, covs * flip[:, None] * flip[None, :])
    np.testing.assert_allclose(mu_a, mu_b, atol=1e-10)
    np.testing.assert_allclose(prec_a, prec_b, rtol=1e-8, atol=1e-8)
    # alone (no predecessor to unwrap towards), a Gaussian's precision is that of its
    # covariance carried by the chart's Jacobian
    for t in range(4):
        s = flip if means[t, QUAT] @ chart.q_refs[0] < 0 else np.ones(8)
        H = chart.jacobian((means[t] * s)[None])[0]
        cov_y = H @ (covs[t] * s[:, None] * s[None, :]) @ H.T
        _, prec_t = chart.gaussians(means[t:t + 1], covs[t:t + 1])
        np.testing.assert_allclose(prec_t[0] @ cov_y, np.eye(7), atol=1e-7)
    # in a sequence, each rotation vector is the same rotation as alone, on some branch
    for t in range(4):
        alone, _ = chart.gaussians(means[t:t + 1], covs[t:t + 1])
        r, r_alone = mu_a[t, 3:6], alone[0, 3:6]
        same = Rotation.from_rotvec(r).inv() * Rotation.from_rotvec(r_alone)
        assert same.magnitude() < 1e-9


# --- small pieces: targets and dynamics -------------------------------------------------------------

def test_stepwise_targets_repeat_each_components_gaussian_for_its_duration():
    rng = np.random.default_rng(0)
    means = rng.standard_normal((3, 2))
    covs = random_spd(rng, 3, 2)
    gmm = GMM(np.ones(3), means, covariances=covs)
    mu, cov = stepwise_targets(gmm, [Segment(2, 3), Segment(0, 1), Segment(1, 2), Segment(2, 1)])
    ks = [2, 2, 2, 0, 1, 1, 2]
    assert mu.shape == (7, 2) and cov.shape == (7, 2, 2)
    np.testing.assert_array_equal(mu, means[ks])
    np.testing.assert_allclose(cov, covs[ks], atol=1e-15)


@given(seed=st.integers(0, 2 ** 32 - 1), dim=st.integers(1, 5), dt=st.floats(1e-3, 1.0))
@SETTINGS
def test_double_integrator_integrates_constant_accelerations(seed, dim, dt):
    rng = np.random.default_rng(seed)
    A, B = double_integrator(dim, dt)
    assert A.shape == (2 * dim, 2 * dim) and B.shape == (2 * dim, dim)
    y, v, u = rng.standard_normal((3, dim))
    nxt = A @ np.concatenate([y, v]) + B @ u
    np.testing.assert_allclose(nxt[:dim], y + dt * v + 0.5 * dt ** 2 * u, atol=1e-12)
    np.testing.assert_allclose(nxt[dim:], v + dt * u, atol=1e-12)


# --- the trackers ---------------------------------------------------------------------------------

def check_dynamics(res: LQTResult, dt: float):
    """Consecutive steps obey the double integrator exactly."""
    np.testing.assert_allclose(res.y[1:], res.y[:-1] + dt * res.v[:-1] + 0.5 * dt ** 2 * res.u,
                               atol=1e-9)
    np.testing.assert_allclose(res.v[1:], res.v[:-1] + dt * res.u, atol=1e-9)


@pytest.mark.parametrize("layout", [Layout.euclidean(3), POSE_GRIPPER], ids=str)
@given(seed=st.integers(0, 2 ** 32 - 1), T=st.integers(2, 15), dt=st.sampled_from([0.01, 0.1]),
       control_cost=st.sampled_from([1e-6, 1e-4, 1e-2]))
@SETTINGS
def test_batch_and_recursive_trackers_agree(layout, seed, T, dt, control_cost):
    rng = np.random.default_rng(seed)
    x0, means, covs = tracking_problem(rng, layout, T)
    batch = lqt_batch(x0, means, covs, layout, dt=dt, control_cost=control_cost)
    recursive = lqt_recursive(x0, means, covs, layout, dt=dt, control_cost=control_cost)
    n = layout.dim - len(layout.pose_starts)
    assert batch.x.shape == (T, layout.dim) and batch.y.shape == batch.v.shape == (T, n)
    assert batch.u.shape == recursive.u.shape == (T - 1, n)
    assert batch.gains is None and recursive.gains.shape == (T - 1, n, 2 * n)
    np.testing.assert_allclose(recursive.x, batch.x, atol=1e-8)
    np.testing.assert_allclose(recursive.y, batch.y, atol=1e-8)
    np.testing.assert_allclose(recursive.v, batch.v, atol=1e-8 * max(1.0, np.abs(batch.v).max()))
    np.testing.assert_allclose(recursive.u, batch.u, atol=1e-8 * max(1.0, np.abs(batch.u).max()))


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("layout", [Layout.euclidean(3), POSE_GRIPPER, TWO_POSES], ids=str)
def test_trajectory_starts_at_x0_and_obeys_the_double_integrator(solver, layout):
    rng = np.random.default_rng(5)
    x0, means, covs = tracking_problem(rng, layout, 12)
    res = solver(x0, means, covs, layout, dt=0.05, control_cost=SHARP)
    chart = TangentSpace.at(x0, layout)
    np.testing.assert_allclose(res.y[0], chart.to_tangent(x0)[0], atol=1e-12)
    np.testing.assert_allclose(res.v[0], 0.0, atol=1e-15)
    expected_x0 = x0.copy()
    for qs in layout.quaternion_slices:
        expected_x0[qs] = x0[qs] / np.linalg.norm(x0[qs])        # x0's own sign
    np.testing.assert_allclose(res.x[0], expected_x0, atol=1e-12)
    check_dynamics(res, 0.05)
    np.testing.assert_allclose(res.x, chart.from_tangent(res.y), atol=1e-12)
    for qs in layout.quaternion_slices:
        np.testing.assert_allclose(np.linalg.norm(res.x[:, qs], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("solver", SOLVERS)
def test_initial_velocity_is_honoured(solver):
    rng = np.random.default_rng(2)
    layout = Layout.euclidean(2)
    x0, means, covs = tracking_problem(rng, layout, 10)
    v0 = np.array([0.7, -0.3])
    res = solver(x0, means, covs, layout, dt=0.1, control_cost=SHARP, v0=v0)
    np.testing.assert_allclose(res.v[0], v0, atol=1e-15)
    check_dynamics(res, 0.1)
    assert not np.allclose(res.y, solver(x0, means, covs, layout, dt=0.1, control_cost=SHARP).y, atol=1e-6)


def test_recursive_gains_are_the_feedback_of_the_optimal_plan():
    # The optimal first control is affine in the start state: u_0(s0 + d) - u_0(s0) = -K_0 d.
    rng = np.random.default_rng(4)
    layout = Layout.euclidean(3)
    x0, means, covs = tracking_problem(rng, layout, 10)
    K = lqt_recursive(x0, means, covs, layout, dt=0.1, control_cost=SHARP).gains
    u0 = lqt_batch(x0, means, covs, layout, dt=0.1, control_cost=SHARP).u[0]
    d = rng.standard_normal(6) * 0.1
    u0_moved = lqt_batch(x0 + d[:3], means, covs, layout, dt=0.1, control_cost=SHARP, v0=d[3:]).u[0]
    np.testing.assert_allclose(u0_moved - u0, -K[0] @ d, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_tracker_needs_two_steps(solver):
    with pytest.raises(ValueError):
        solver(np.zeros(2), np.zeros((1, 2)), np.eye(2)[None], Layout.euclidean(2), dt=0.1)


# --- precision decides how closely a mean is passed ---------------------------------------------------

def via_point_error(solver, precision: float) -> float:
    """Distance at step 15 to a via-point of the given precision (other steps nearly free)."""
    T, via = 30, np.array([1.0, 1.0, 1.0])
    means = np.zeros((T, 3))
    means[15] = via
    covs = np.tile(1e3 * np.eye(3), (T, 1, 1))
    covs[15] = np.eye(3) / precision
    res = solver(np.zeros(3), means, covs, Layout.euclidean(3), dt=0.1, control_cost=SHARP)
    return float(np.linalg.norm(res.y[15] - via))


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_tight_via_point_is_passed_and_a_loose_one_is_not(solver):
    assert via_point_error(solver, 1e8) < 1e-6
    assert via_point_error(solver, 1e-4) > 1.5  # barely leaves the start (|via| = 1.73)


@pytest.mark.parametrize("solver", SOLVERS)
def test_via_point_error_decreases_as_precision_grows(solver):
    errors = [via_point_error(solver, lam) for lam in np.logspace(-4, 8, 13)]
    assert np.all(np.diff(errors) < 0), errors
    assert errors[0] / errors[-1] > 1e8


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_tight_orientation_via_point_is_passed(solver):
    q0 = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_quat()
    q_via = Rotation.from_euler("xyz", [60, 40, -50], degrees=True).as_quat()
    x0 = np.concatenate([[0.0, 0, 0], q0, [0.08]])
    T = 25
    means = np.tile(x0, (T, 1))
    means[12, QUAT] = -q_via  # sign must not matter
    covs = np.tile(1e3 * np.eye(8), (T, 1, 1))
    covs[12] = 1e-8 * np.eye(8)
    res = solver(x0, means, covs, POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    assert angle_between(res.x[12, QUAT], q_via) < 1e-5
    assert angle_between(res.x[12, QUAT], q0) > 0.5


# --- orientations -----------------------------------------------------------------------------------

@pytest.mark.parametrize("solver", SOLVERS)
def test_a_negated_target_quaternion_gives_the_same_trajectory(solver):
    rng = np.random.default_rng(8)
    x0, means, covs = tracking_problem(rng, POSE_GRIPPER, 15)
    means[:] = means[0]                                   # a constant target
    flip = POSE_GRIPPER.quaternion_flip(0)
    plus = solver(x0, means * np.where(means[0, QUAT] @ x0[QUAT] < 0, flip, 1.0), covs,
                  POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    minus = solver(x0, means * np.where(means[0, QUAT] @ x0[QUAT] < 0, 1.0, flip),
                   covs * flip[:, None] * flip[None, :], POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    np.testing.assert_allclose(minus.x, plus.x, atol=1e-9)
    # with an isotropic covariance the sign of the mean alone is flipped
    iso = np.tile(1e-2 * np.eye(8), (15, 1, 1))
    a = solver(x0, means, iso, POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    b = solver(x0, means * flip, iso, POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    # and so is the sign of the start orientation, which the output quaternions keep
    c = solver(x0 * flip, means, iso, POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    np.testing.assert_allclose(c.x, a.x * flip, atol=1e-9)
    assert angle_between(a.x[-1, QUAT], means[0, QUAT]) < angle_between(x0[QUAT], means[0, QUAT])


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_yaw_target_across_pi_is_reached_the_short_way(solver):
    q_start = Rotation.from_euler("z", 170, degrees=True).as_quat()
    q_goal = Rotation.from_euler("z", -170, degrees=True).as_quat()
    x0 = np.concatenate([[0.0, 0, 0], q_start, [0.0]])
    T = 40
    means = np.tile(np.concatenate([[0.0, 0, 0], q_goal, [0.0]]), (T, 1))
    res = solver(x0, means, np.tile(1e-2 * np.eye(8), (T, 1, 1)), POSE_GRIPPER, dt=0.05, control_cost=SHARP)
    to_start = np.degrees(angle_between(res.x[:, QUAT], q_start))
    assert to_start[-1] == pytest.approx(20.0, abs=0.1)
    assert to_start.max() < 25.0                      # the long way round would pass 180
    yaw = np.degrees(Rotation.from_quat(res.x[:, QUAT]).as_euler("zyx")[:, 0])
    assert np.all(np.abs(yaw) > 160.0)                 # never swings through yaw 0
    # it stays a rotation about z
    np.testing.assert_allclose(res.x[:, [3, 4]], 0.0, atol=1e-12)


def _yaw_state(yaw: float, tool_down: bool = False) -> np.ndarray:
    rot = Rotation.from_euler("z", yaw) * (Rotation.from_euler("x", np.pi) if tool_down
                                           else Rotation.identity())
    return np.r_[0.4, 0.0, 0.3, rot.as_quat(), 0.04]


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_turn_past_the_far_side_of_the_start_goes_the_short_way(solver):
    """Targets at 150 then 210 degrees of yaw from a start at 0: turn 60 degrees, not 300 back."""
    x0 = _yaw_state(0.0)
    means = np.array([_yaw_state(np.radians(150))] * 20 + [_yaw_state(np.radians(210))] * 20)
    covs = np.tile(np.diag([1e-4] * 3 + [1e-4] * 4 + [1e-4]), (40, 1, 1))
    res = solver(x0, means, covs, POSE_GRIPPER, dt=0.1)        # smooth: the turn takes steps
    yaw = Rotation.from_quat(res.x[:, QUAT]).as_euler("zyx")[:, 0]
    later = np.unwrap(yaw[15:])
    assert np.all(np.abs(np.diff(later)) < np.radians(30))        # no fast unwinding
    assert np.all(np.abs(later) > np.radians(120))                # never back near yaw 0
    assert angle_between(res.x[-1, QUAT], means[-1, QUAT]) < np.radians(1)


def test_jacobian_includes_the_normalisation_of_a_non_unit_quaternion():
    chart = TangentSpace.at(_yaw_state(0.2), POSE_GRIPPER)
    x = _yaw_state(1.0)
    x[QUAT] *= 0.7
    H = chart.jacobian(x[None])[0]
    eps = 1e-6
    for j in range(8):
        dx = np.eye(8)[j] * eps
        fd = (chart.to_tangent(x + dx) - chart.to_tangent(x - dx))[0] / (2 * eps)
        np.testing.assert_allclose(H[:, j], fd, atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_bad_inputs_are_refused(solver):
    x0, means, covs = tracking_problem(np.random.default_rng(0), POSE_GRIPPER, 5)
    with pytest.raises(ValueError, match="time step must be positive"):
        solver(x0, means, covs, POSE_GRIPPER, dt=0.0)
    with pytest.raises(ValueError, match="need x0"):
        solver(x0[:7], means, covs, POSE_GRIPPER, dt=0.1)
    with pytest.raises(ValueError, match="v0 must be"):
        solver(x0, means, covs, POSE_GRIPPER, dt=0.1, v0=np.zeros(8))


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_turn_of_several_revolutions_stays_continuous(solver):
    """A yaw ramp to 3.4 pi (screwing): the targets unwrap on ever further branches."""
    x0 = _yaw_state(0.0)
    yaws = np.linspace(0.0, 3.4 * np.pi, 60) + 0.013       # never exactly on 2 pi k
    means = np.array([_yaw_state(y) for y in yaws])
    covs = np.tile(np.diag([1e-4] * 8), (60, 1, 1))
    res = solver(x0, means, covs, POSE_GRIPPER, dt=0.1, control_cost=SHARP)
    q = res.x[:, QUAT]
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.9)
    travelled = np.sum(2 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0, 1)))
    assert travelled == pytest.approx(3.4 * np.pi, rel=0.05)


def test_a_full_turn_back_to_the_start_orientation_is_refused():
    x0 = _yaw_state(0.0)
    means = np.array([_yaw_state(y) for y in np.linspace(0.5, 2 * np.pi, 13)])
    covs = np.tile(np.diag([1e-4] * 8), (13, 1, 1))
    with pytest.raises(ValueError, match="full turn"):
        lqt_recursive(x0, means, covs, POSE_GRIPPER, dt=0.1)


def test_extra_turns_take_a_turn_the_long_way_round():
    """Targets at yaw 100 deg: the tracker turns +100 deg; with the last targets a full turn back
    it turns -260 deg instead and ends in the same orientation."""
    layout = Layout.pose_and(0)
    T = 40
    q_end = Rotation.from_euler("z", np.radians(100)).as_quat()
    means = np.array([np.r_[0, 0, 0, 0, 0, 0, 1.0] if t < 5 else np.r_[0, 0, 0, q_end] for t in range(T)])
    covariances = np.tile(np.eye(7) * 1e-4, (T, 1, 1))
    x0 = means[0]
    short = lqt_recursive(x0, means, covariances, layout, dt=0.1)
    extra = np.r_[np.zeros(5, int), -np.ones(T - 5, int)]
    long = lqt_recursive(x0, means, covariances, layout, dt=0.1, extra_turns=extra)
    assert short.y[-1, 5] == pytest.approx(np.radians(100), abs=np.radians(3))
    assert long.y[-1, 5] == pytest.approx(np.radians(-260), abs=np.radians(3))
    assert long.y[:, 5].max() < 1e-3 and long.y[:, 5].min() < -np.pi   # the other way, past the half-turn
    end = Rotation.from_quat(long.x[-1, 3:]).inv() * Rotation.from_quat(short.x[-1, 3:])
    assert np.degrees(end.magnitude()) < 3
    with pytest.raises(ValueError, match="one entry per target"):
        lqt_recursive(x0, means, covariances, layout, dt=0.1, extra_turns=extra[:-1])
