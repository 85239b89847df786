"""Tests for skillcell.models.tpgmm: EM fit, parameter recovery, product in new frames, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation
from scipy.stats import multivariate_normal

from skillcell.models.frames import Frame, Layout, align_hemisphere, project
from skillcell.models.tpgmm import TPGMM, fit_tpgmm, product_in_frames

seeds = st.integers(min_value=0, max_value=2**32 - 1)


# --------------------------------------------------------------------------- independent helpers


def hamilton(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product of scalar-last quaternions (written out, not via the code under test)."""
    x1, y1, z1, w1 = np.moveaxis(np.asarray(q1, dtype=float), -1, 0)
    x2, y2, z2, w2 = np.moveaxis(np.asarray(q2, dtype=float), -1, 0)
    return np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                     w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2], axis=-1)


def pose_map(pose: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of a pose acting on a state ``[x, y, z, qx, qy, qz, qw, extra...]``, by hand."""
    A = np.eye(dim)
    A[:3, :3] = Rotation.from_quat(pose[3:]).as_matrix()
    A[3:7, 3:7] = np.stack([hamilton(pose[3:], e) for e in np.eye(4)], axis=1)
    b = np.zeros(dim)
    b[:3] = pose[:3]
    return A, b


def compose(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
    """The pose ``a * b`` (b expressed in a), with the plain Hamilton product (no sign choice)."""
    R = Rotation.from_quat(pose_a[3:])
    return np.concatenate([R.apply(pose_b[:3]) + pose_a[:3], hamilton(pose_a[3:], pose_b[3:])])


def random_pose(rng: np.random.Generator, spread: float = 1.0) -> np.ndarray:
    q = rng.normal(size=4)
    return np.concatenate([rng.normal(size=3) * spread, q / np.linalg.norm(q)])


def random_spd(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    m = rng.normal(size=(d, d))
    return scale * (m @ m.T / d + 0.2 * np.eye(d))


def brute_product(means: np.ndarray, covs: np.ndarray, frames: list[tuple[np.ndarray, np.ndarray]]):
    """World GMM parameters of Euclidean TP-GMM parameters ``(K, P, D)``, ``(K, P, D, D)``."""
    k_count, p_count, _ = means.shape
    out_mu, out_cov, world = [], [], []
    for k in range(k_count):
        ms = [A @ means[k, p] + b for p, (A, b) in enumerate(frames)]
        cs = [A @ covs[k, p] @ A.T for p, (A, b) in enumerate(frames)]
        lam = sum(np.linalg.inv(c) for c in cs)
        cov = np.linalg.inv(lam)
        out_mu.append(cov @ sum(np.linalg.inv(c) @ m for c, m in zip(cs, ms, strict=True)))
        out_cov.append(cov)
        world.append((ms, cs))
    return np.array(out_mu), np.array(out_cov), world


# A known Euclidean TP-GMM, D=3, P=2, K=3: each component is tight in one frame, loose in the other,
# so the data seen from its own frame follow its local Gaussian and the parameters are identifiable.
TRUE_WEIGHTS = np.array([0.3, 0.45, 0.25])
ATTACHED = [0, 1, 0]  # the frame each component is tight in


def true_model() -> TPGMM:
    rng = np.random.default_rng(2024)
    tight_means = np.array([[0.5, 0.0, 0.0], [0.0, 0.4, 0.2], [-0.3, 0.3, 0.1]])
    means = np.zeros((3, 2, 3))
    covs = np.zeros((3, 2, 3, 3))
    for k, a in enumerate(ATTACHED):
        means[k, a] = tight_means[k]
        covs[k, a] = random_spd(rng, 3, scale=1e-3)         # std of a few cm
        means[k, 1 - a] = rng.normal(size=3)
        covs[k, 1 - a] = 9.0 * np.eye(3)                    # std 3: barely informative
    return TPGMM(TRUE_WEIGHTS.copy(), means, covs, Layout.euclidean(3))


def sample_demos(model: TPGMM, n_demos: int, n_per_demo: int, rng: np.random.Generator):
    """Local data of demonstrations in random rigid frames, each time-ordered by component."""
    Zs, labels = [], []
    for _ in range(n_demos):
        frames = [(Rotation.random(random_state=rng.integers(2**31)).as_matrix(),
                   rng.normal(size=3) * 1.5) for _ in range(model.n_frames)]
        mu, cov, _ = brute_product(model.means, model.covariances, frames)
        counts = rng.multinomial(n_per_demo, model.weights)
        x = np.concatenate([rng.multivariate_normal(mu[k], cov[k], size=c) for k, c in enumerate(counts)])
        Zs.append(project(x, [Frame(A, b) for A, b in frames]))
        labels.append(np.repeat(np.arange(model.n_components), counts))
    return np.concatenate(Zs), np.concatenate(labels)


def pose_demos(rng: np.random.Generator, n_demos: int = 6, n: int = 40):
    """World pose+gripper data (D=8) of demonstrations that approach frame 0, then frame 1."""
    layout = Layout.pose_and(1)
    offsets = [np.array([0.1, 0.0, 0.05, *Rotation.from_rotvec([0.3, 0.0, 0.2]).as_quat()]),
               np.array([0.0, -0.1, 0.1, *Rotation.from_rotvec([0.0, -0.4, 1.0]).as_quat()])]
    grip = [0.08, 0.0]
    xs, frame_poses = [], []
    for _ in range(n_demos):
        poses = [random_pose(rng), random_pose(rng)]
        x = np.zeros((n, 8))
        for i in range(n):
            half = 0 if i < n // 2 else 1
            noise = Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_quat()
            local = np.concatenate([offsets[half][:3] + rng.normal(size=3) * 0.01,
                                    hamilton(offsets[half][3:], noise)])
            x[i, :7] = compose(poses[half], local)
            x[i, 7] = grip[half] + rng.normal() * 0.005
        xs.append(x)
        frame_poses.append(poses)
    return layout, xs, frame_poses


def local_data(xs, frame_poses, layout):
    return np.concatenate([project(x, [Frame.from_pose(p, layout) for p in poses])
                           for x, poses in zip(xs, frame_poses, strict=True)])


def assert_models_close(m1: TPGMM, m2: TPGMM, atol: float = 1e-8) -> None:
    np.testing.assert_allclose(m1.weights, m2.weights, atol=atol)
    np.testing.assert_allclose(m1.means, m2.means, atol=atol)
    np.testing.assert_allclose(m1.covariances, m2.covariances, atol=atol)


def assert_nondecreasing(objective: np.ndarray) -> None:
    steps = np.diff(objective)
    slack = 1e-9 * np.abs(objective[:-1])
    assert np.all(steps >= -slack), f"EM objective decreased: {steps.min()} at {np.argmin(steps)}"


# --------------------------------------------------------------------------- EM


@settings(max_examples=25, deadline=None)
@given(seed=seeds, k=st.integers(1, 5), init=st.sampled_from(["kbins", "kmeans"]),
       pose=st.booleans())
def test_em_objective_never_decreases(seed, k, init, pose):
    rng = np.random.default_rng(seed)
    if pose:
        layout, xs, poses = pose_demos(rng, n_demos=4, n=30)
        Z = local_data(xs, poses, layout)
        lengths = [30] * 4
    else:
        layout = Layout.euclidean(3)
        Z, _ = sample_demos(true_model(), 5, 60, rng)
        lengths = [60] * 5
    fit = fit_tpgmm(Z, k, layout, lengths=lengths, init=init, seed=seed % 1000, tol=0.0, max_iter=40)
    assert fit.trace.n_iter >= 2
    assert np.isfinite(fit.trace.objective).all()
    assert_nondecreasing(fit.trace.objective)
    assert fit.responsibilities.shape == (len(Z), k)
    np.testing.assert_allclose(fit.responsibilities.sum(axis=1), 1.0)


def test_em_objective_never_decreases_with_more_components_than_clusters():
    """Components that lose all their data (the 'alive' branch of the M-step) keep EM monotone."""
    rng = np.random.default_rng(7)
    Z = np.concatenate([rng.normal(size=(40, 1, 2)) * 0.01, rng.normal(size=(40, 1, 2)) * 0.01 + 5.0])
    for init in ("kbins", "kmeans"):
        fit = fit_tpgmm(Z, 6, Layout.euclidean(2), init=init, tol=0.0, max_iter=60, seed=3)
        assert_nondecreasing(fit.trace.objective)


def test_single_component_fit_is_the_closed_form_map_estimate():
    """K=1: weights 1, means the sample means, Sigma = (S + diag(reg)) / (N + 1), and the objective."""
    rng = np.random.default_rng(8)
    n, p, d = 50, 2, 3
    Z = rng.normal(size=(n, p, d)) * [1.0, 0.5, 2.0] + [1.0, -2.0, 0.5]
    Z[:, 1, 2] = 0.7  # a constant coordinate: only the prior keeps its covariance invertible
    reg = np.array([1e-3, 2e-3, 1e-4])
    fit = fit_tpgmm(Z, 1, Layout.euclidean(d), reg_covar=reg)
    model = fit.model
    np.testing.assert_allclose(model.weights, [1.0])
    np.testing.assert_allclose(model.means[0], Z.mean(axis=0), rtol=1e-12, atol=1e-12)
    for f in range(p):
        diff = Z[:, f] - Z[:, f].mean(axis=0)
        expected = (diff.T @ diff + np.diag(reg)) / (n + 1)
        np.testing.assert_allclose(model.covariances[0, f], expected, rtol=1e-9, atol=1e-15)
    assert model.covariances[0, 1, 2, 2] == pytest.approx(reg[2] / (n + 1), rel=1e-9)
    # The objective is the log-likelihood plus the Wishart log-prior, as documented.
    ll = sum(multivariate_normal(model.means[0, f], model.covariances[0, f]).logpdf(Z[:, f]).sum()
             for f in range(p))
    prior = sum(-0.5 * (np.linalg.slogdet(S)[1] + np.trace(np.diag(reg) @ np.linalg.inv(S)))
                for S in model.covariances[0])
    assert fit.trace.log_likelihood[-1] == pytest.approx(ll, rel=1e-10)
    assert fit.trace.objective[-1] == pytest.approx(ll + prior, rel=1e-10)
    assert fit.trace.converged


def test_trace_log_likelihood_matches_direct_evaluation():
    rng = np.random.default_rng(9)
    Z, _ = sample_demos(true_model(), 6, 80, rng)
    fit = fit_tpgmm(Z, 3, Layout.euclidean(3), lengths=[80] * 6, init="kmeans")
    assert fit.trace.converged
    np.testing.assert_allclose(fit.trace.log_likelihood[-1], fit.model.log_likelihood(Z).sum(), rtol=1e-9)
    # The final responsibilities are the posterior under the returned model.
    direct = fit.model.component_log_likelihood(Z) + np.log(fit.model.weights)
    direct = np.exp(direct - direct.max(axis=1, keepdims=True))
    np.testing.assert_allclose(fit.responsibilities, direct / direct.sum(axis=1, keepdims=True), atol=1e-8)


def test_fit_is_translation_equivariant_far_from_the_origin():
    """Data a long way from the origin (the EM centres its sufficient statistics) fit the same."""
    rng = np.random.default_rng(10)
    Z, _ = sample_demos(true_model(), 5, 60, rng)
    offset = np.array([[1e6, -2e6, 5e5], [-3e5, 1e6, 2e6]])
    fit = fit_tpgmm(Z, 3, Layout.euclidean(3), lengths=[60] * 5)
    far = fit_tpgmm(Z + offset, 3, Layout.euclidean(3), lengths=[60] * 5)
    np.testing.assert_allclose(far.model.weights, fit.model.weights, atol=1e-8)
    np.testing.assert_allclose(far.model.means - offset, fit.model.means, atol=1e-7)
    np.testing.assert_allclose(far.model.covariances, fit.model.covariances, rtol=1e-5, atol=1e-10)
    np.testing.assert_allclose(far.trace.log_likelihood[-1], fit.trace.log_likelihood[-1], rtol=1e-7)


def _two_tight_clusters(offset: float, sigma: float, n: int = 200):
    rng = np.random.default_rng(11)
    a = rng.normal(size=(n, 1, 2)) * sigma + offset
    b = rng.normal(size=(n, 1, 2)) * sigma - offset
    return np.concatenate([a, b]), a, b


def _assert_tight_clusters_fit(offset: float, sigma: float, reg: float) -> None:
    Z, a, b = _two_tight_clusters(offset, sigma)
    fit = fit_tpgmm(Z, 2, Layout.euclidean(2), reg_covar=reg)
    order = np.argsort(fit.model.means[:, 0, 0])[::-1]  # component at +offset first
    for k, cluster in zip(order, (a, b), strict=True):
        diff = cluster[:, 0] - cluster[:, 0].mean(axis=0)  # two-pass scatter
        expected = (diff.T @ diff + reg * np.eye(2)) / (len(cluster) + 1)
        np.testing.assert_allclose(fit.model.covariances[k, 0], expected, rtol=1e-6, atol=1e-3 * reg)
    np.testing.assert_allclose(fit.trace.log_likelihood[-1], fit.model.log_likelihood(Z).sum(), rtol=1e-9)


def test_tight_clusters_fit_exactly():
    _assert_tight_clusters_fit(offset=1.0, sigma=1e-3, reg=1e-12)


def test_tight_clusters_far_from_the_data_mean_fit_exactly():
    _assert_tight_clusters_fit(offset=100.0, sigma=1e-5, reg=1e-14)


# --------------------------------------------------------------------------- parameter recovery


def test_parameters_of_a_known_tpgmm_are_recovered():
    truth = true_model()
    rng = np.random.default_rng(12)
    n_demos, n_per = 15, 120
    Z, labels = sample_demos(truth, n_demos, n_per, rng)
    fit = fit_tpgmm(Z, 3, Layout.euclidean(3), lengths=[n_per] * n_demos, init="kbins")
    model = fit.model
    # Match fitted to true components by their means in the frame each true component is tight in.
    cost = np.array([[np.linalg.norm(model.means[j, ATTACHED[k]] - truth.means[k, ATTACHED[k]])
                      for j in range(3)] for k in range(3)])
    rows, cols = linear_sum_assignment(cost)
    for k, j in zip(rows, cols, strict=True):
        a = ATTACHED[k]
        assert model.weights[j] == pytest.approx(truth.weights[k], abs=0.04)
        np.testing.assert_allclose(model.means[j, a], truth.means[k, a], atol=0.01)
        rel = (np.linalg.norm(model.covariances[j, a] - truth.covariances[k, a])
               / np.linalg.norm(truth.covariances[k, a]))
        assert rel < 0.2, f"component {k}: covariance off by {rel:.0%}"
    # Samples are assigned to the component that generated them.
    assigned = np.argmax(fit.responsibilities, axis=1)
    assert np.mean(cols[labels] == assigned) > 0.99
    # In new frames, the fitted model predicts where the true one does.
    new = [(Rotation.random(random_state=5).as_matrix(), np.array([0.5, -1.0, 0.3])),
           (Rotation.random(random_state=6).as_matrix(), np.array([-1.0, 0.2, 0.8]))]
    mu_true, _, _ = brute_product(truth.means, truth.covariances, new)
    gmm = model.in_frames([Frame(A, b) for A, b in new])
    np.testing.assert_allclose(gmm.means[cols], mu_true, atol=0.02)


def test_kmeans_init_recovers_shuffled_clusters():
    """k-means needs no time order: shuffled samples of a known model (one frame) are recovered."""
    rng = np.random.default_rng(24)
    weights = np.array([0.2, 0.5, 0.3])
    means = np.array([[[2.0, 0.0, 0.0]], [[0.0, 2.0, 1.0]], [[-2.0, -1.0, 0.5]]])
    covs = np.stack([random_spd(rng, 3, scale=0.05)[None] for _ in range(3)])
    labels = rng.choice(3, size=1500, p=weights)
    Z = np.stack([rng.multivariate_normal(means[k, 0], covs[k, 0]) for k in labels])[:, None, :]
    for seed in (0, 1, 2):
        model = fit_tpgmm(Z, 3, Layout.euclidean(3), init="kmeans", seed=seed).model
        order = [int(np.argmin(np.linalg.norm(model.means[:, 0] - m[0], axis=1))) for m in means]
        assert sorted(order) == [0, 1, 2]
        np.testing.assert_allclose(model.weights[order], weights, atol=0.04)
        np.testing.assert_allclose(model.means[order], means, atol=0.05)
        np.testing.assert_allclose(model.covariances[order], covs, atol=0.015)


# --------------------------------------------------------------------------- product in new frames


def test_product_in_new_frames_equals_brute_force_with_non_orthogonal_frames():
    rng = np.random.default_rng(13)
    k, p, d = 2, 3, 3
    weights = np.array([0.35, 0.65])
    means = rng.normal(size=(k, p, d))
    covs = np.stack([np.stack([random_spd(rng, d, scale=rng.uniform(0.3, 2.0)) for _ in range(p)])
                     for _ in range(k)])
    model = TPGMM(weights, means, covs, Layout.euclidean(d))
    frames = []
    for _ in range(p):
        A = rng.normal(size=(d, d)) + 1.5 * np.eye(d)
        assert not np.allclose(A @ A.T, np.eye(d), atol=0.1)  # really not orthogonal
        assert abs(np.linalg.det(A)) > 0.1
        frames.append((A, rng.normal(size=d)))
    gmm = model.in_frames([Frame(A, b) for A, b in frames])
    mu, cov, world = brute_product(means, covs, frames)
    np.testing.assert_allclose(gmm.weights, weights)
    np.testing.assert_allclose(gmm.means, mu, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(gmm.covariances, cov, rtol=1e-8, atol=1e-12)
    # Component k's log-density is sum_p log N(x | A_p mu_p + b_p, A_p S_p A_p^T) up to a constant.
    x = rng.normal(size=(7, d)) * 2
    comp = gmm.component_log_pdf(x)
    for j in range(k):
        ms, cs = world[j]
        brute = sum(multivariate_normal(m, c).logpdf(x) for m, c in zip(ms, cs, strict=True))
        diff = brute - comp[:, j]
        np.testing.assert_allclose(diff, diff[0], atol=1e-9 * np.abs(brute).max())


def test_frame_gaussians_map_local_gaussians_to_the_world():
    rng = np.random.default_rng(14)
    means = rng.normal(size=(1, 2, 3))
    covs = np.stack([np.stack([random_spd(rng, 3) for _ in range(2)])])
    model = TPGMM(np.array([1.0]), means, covs, Layout.euclidean(3))
    frames = [(rng.normal(size=(3, 3)) + 2 * np.eye(3), rng.normal(size=3)) for _ in range(2)]
    mu, lam = model.frame_gaussians([Frame(A, b) for A, b in frames])
    for p, (A, b) in enumerate(frames):
        np.testing.assert_allclose(mu[0, p], A @ means[0, p] + b, rtol=1e-12)
        np.testing.assert_allclose(lam[0, p], np.linalg.inv(A @ covs[0, p] @ A.T), rtol=1e-8)


# --------------------------------------------------------------------------- invariances (pose layout)


def test_invariance_to_the_world_frame():
    rng = np.random.default_rng(15)
    layout, xs, poses = pose_demos(rng)
    W = random_pose(rng, spread=3.0)
    A_W, b_W = pose_map(W, 8)
    xs_w = [x @ A_W.T + b_W for x in xs]  # every world sample moved by W
    poses_w = [[compose(W, p) for p in ps] for ps in poses]
    lengths = [len(x) for x in xs]
    Z, Z_w = local_data(xs, poses, layout), local_data(xs_w, poses_w, layout)
    np.testing.assert_allclose(Z_w, Z, atol=1e-9)  # local views do not depend on the world frame

    fit = fit_tpgmm(Z, 2, layout, lengths=lengths)
    fit_w = fit_tpgmm(Z_w, 2, layout, lengths=lengths)
    assert_models_close(fit.model, fit_w.model, atol=1e-7)
    np.testing.assert_allclose(fit_w.trace.log_likelihood, fit.trace.log_likelihood, rtol=1e-8)
    np.testing.assert_allclose(fit_w.model.log_likelihood(Z_w), fit.model.log_likelihood(Z), rtol=1e-8)

    new = [random_pose(rng), random_pose(rng)]
    gmm = fit.model.in_frames([Frame.from_pose(p, layout) for p in new])
    gmm_w = fit_w.model.in_frames([Frame.from_pose(compose(W, p), layout) for p in new])
    np.testing.assert_allclose(gmm_w.weights, gmm.weights, atol=1e-8)
    for k in range(2):
        expected_mean = A_W @ gmm.means[k] + b_W
        expected_cov = A_W @ gmm.covariances[k] @ A_W.T
        s = np.sign(expected_mean[3:7] @ gmm_w.means[k, 3:7])  # the same rotation, either sign
        flip = np.ones(8)
        flip[3:7] = s
        np.testing.assert_allclose(gmm_w.means[k], flip * expected_mean, atol=1e-6)
        np.testing.assert_allclose(gmm_w.covariances[k], expected_cov * np.outer(flip, flip), atol=1e-8)
        assert gmm_w.means[k, 6] >= 0.0 and gmm.means[k, 6] >= 0.0  # canonical sign
    # Corresponding world points score alike (|det A_W| = 1).
    x_test = pose_demos(np.random.default_rng(16), n_demos=1)[1][0]
    np.testing.assert_allclose(gmm_w.log_pdf(x_test @ A_W.T + b_W), gmm.log_pdf(x_test), rtol=1e-7)


@pytest.mark.parametrize("q_frame", [[0.0, 0.0, -0.6, -0.8], [0.1, 0.0, -0.6, -0.8], [0.0, 0.0, 0.6, -0.8]])
def test_in_frames_means_have_canonical_sign(q_frame):
    """Including yaw-only frames, whose product mean has qx == 0 exactly (ties between 0.0 and -0.0)."""
    layout = Layout.pose_and(1)
    means = np.zeros((1, 2, 8))
    means[0, :, 6] = 1.0
    covs = np.broadcast_to(np.eye(8) * 0.01, (1, 2, 8, 8)).copy()
    model = TPGMM(np.array([1.0]), means, covs, layout)
    q = np.array(q_frame) / np.linalg.norm(q_frame)
    gmm = model.in_frames([Frame.from_pose(np.r_[0.0, 0.0, 0.0, q], layout),
                           Frame.from_pose(np.r_[1.0, 0.0, 0.0, q], layout)])
    np.testing.assert_allclose(gmm.means[0, 3:7], q if q[3] >= 0 else -q, atol=1e-12)
    np.testing.assert_allclose(gmm.means[0, :3], [0.5, 0.0, 0.0], atol=1e-12)


def _flip_quaternions(x: np.ndarray, rows: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[rows, 3:7] *= -1.0
    return out


def _sign_flipped_data(rng: np.random.Generator):
    layout, xs, poses = pose_demos(rng)
    xs_f = [_flip_quaternions(x, rng.random(len(x)) < 0.5) for x in xs]   # samples: q -> -q
    poses_f = [[p.copy() for p in ps] for ps in poses]
    for ps in poses_f[::2]:
        ps[1][3:] *= -1.0                                                   # frame poses: q -> -q
    return layout, xs, poses, local_data(xs, poses, layout), local_data(xs_f, poses_f, layout)


def test_fit_is_invariant_to_quaternion_signs():
    layout, xs, poses, Z, Z_f = _sign_flipped_data(np.random.default_rng(17))
    assert not np.allclose(Z, Z_f)  # the signs really differ
    lengths = [len(x) for x in xs]
    for init in ("kbins", "kmeans"):
        fit = fit_tpgmm(Z, 2, layout, lengths=lengths, init=init)
        fit_f = fit_tpgmm(Z_f, 2, layout, lengths=lengths, init=init)
        assert_models_close(fit.model, fit_f.model, atol=1e-10)
        np.testing.assert_allclose(fit_f.trace.objective, fit.trace.objective, rtol=1e-12)
        np.testing.assert_allclose(fit_f.responsibilities, fit.responsibilities, atol=1e-10)


def test_instantiated_gmm_is_invariant_to_quaternion_signs():
    rng = np.random.default_rng(18)
    layout, xs, poses, Z, _ = _sign_flipped_data(rng)
    model = fit_tpgmm(Z, 2, layout, lengths=[len(x) for x in xs]).model
    new = [random_pose(rng), random_pose(rng)]
    x_test = pose_demos(np.random.default_rng(19), n_demos=1)[1][0]
    x_flip = _flip_quaternions(x_test, np.arange(len(x_test)) % 2 == 0)
    reference = model.in_frames([Frame.from_pose(p, layout) for p in new])
    lp = reference.log_pdf(x_test)
    np.testing.assert_allclose(reference.log_pdf(x_flip), lp, rtol=1e-12)
    for negate in ([True, False], [False, True], [True, True]):
        flipped_poses = [np.concatenate([p[:3], -p[3:]]) if n else p
                         for p, n in zip(new, negate, strict=True)]
        gmm = model.in_frames([Frame.from_pose(p, layout) for p in flipped_poses])
        np.testing.assert_allclose(gmm.means, reference.means, atol=1e-12)
        np.testing.assert_allclose(gmm.covariances, reference.covariances, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(gmm.log_pdf(x_test), lp, rtol=1e-10)
        np.testing.assert_allclose(gmm.log_pdf(x_flip), lp, rtol=1e-10)


def test_model_log_likelihood_is_invariant_to_quaternion_signs():
    layout, xs, poses, Z, Z_f = _sign_flipped_data(np.random.default_rng(20))
    fit = fit_tpgmm(Z, 2, layout, lengths=[len(x) for x in xs])
    model = fit.model
    np.testing.assert_allclose(model.log_likelihood(Z_f), model.log_likelihood(Z), rtol=1e-10)
    np.testing.assert_allclose(model.component_log_likelihood(Z_f), model.component_log_likelihood(Z),
                               rtol=1e-10)
    np.testing.assert_allclose(model.log_likelihood(Z_f).sum(), fit.trace.log_likelihood[-1], rtol=1e-8)


def _yaw_data(centre: float, rng: np.random.Generator, n: int = 300):
    yaw = np.angle(np.exp(1j * (centre + rng.normal(size=n) * 0.05)))  # wrapped to (-pi, pi]
    rp = rng.normal(size=(n, 2)) * 0.02
    q = Rotation.from_euler("xyz", np.column_stack([rp, yaw])).as_quat()
    x = np.column_stack([rng.normal(size=(n, 3)) * 0.05, q, 0.04 + rng.normal(size=n) * 0.005])
    return x, yaw


def test_yaw_straddling_pi_fits_one_tight_component():
    layout = Layout.pose_and(1)
    frame_poses = [np.array([0, 0, 0, 0, 0, 0, 1.0]),
                   np.array([0.5, 0.2, 0.0, *Rotation.from_rotvec([0.3, 0.0, 0.0]).as_quat()])]
    frames = [Frame.from_pose(p, layout) for p in frame_poses]
    x_pi, yaw = _yaw_data(np.pi, np.random.default_rng(21))
    x_0, _ = _yaw_data(0.0, np.random.default_rng(21))  # the same noise around yaw 0
    assert (yaw > 0).any() and (yaw < 0).any()           # really straddles +-pi
    assert x_pi[:, 5].min() < -0.9 and x_pi[:, 5].max() > 0.9  # raw qz on both hemispheres
    fit_pi = fit_tpgmm(project(x_pi, frames), 1, layout)
    fit_0 = fit_tpgmm(project(x_0, frames), 1, layout)
    for fit in (fit_pi, fit_0):
        for p in range(2):
            q_cov = fit.model.covariances[0, p][3:7, 3:7]
            assert np.linalg.eigvalsh(q_cov).max() < 2e-3  # yaw std 0.05 rad: quaternion std 0.025
    # Yaw pi is a fixed rotation of yaw 0: the fit is as good, to rounding.
    np.testing.assert_allclose(fit_pi.trace.log_likelihood[-1], fit_0.trace.log_likelihood[-1], rtol=1e-8)
    for p in range(2):
        np.testing.assert_allclose(np.linalg.eigvalsh(fit_pi.model.covariances[0, p]),
                                   np.linalg.eigvalsh(fit_0.model.covariances[0, p]), rtol=1e-6, atol=1e-12)
    # The instantiated GMM scores the raw (mixed-sign) samples like their yaw-0 counterparts.
    np.testing.assert_allclose(fit_pi.model.in_frames(frames).log_pdf(x_pi),
                               fit_0.model.in_frames(frames).log_pdf(x_0), rtol=1e-6)
    # So does the model's own log-likelihood of the raw local data.
    np.testing.assert_allclose(fit_pi.model.log_likelihood(project(x_pi, frames)),
                               fit_0.model.log_likelihood(project(x_0, frames)), rtol=1e-6)
    # Without hemisphere alignment the quaternion spread would be that of antipodes.
    assert np.linalg.eigvalsh(np.cov(x_pi[:, 3:7].T)).max() > 0.5
    assert np.linalg.eigvalsh(np.cov(align_hemisphere(x_pi, layout)[:, 3:7].T)).max() < 2e-3


# --------------------------------------------------------------------------- validation, reproducibility


def _small_data():
    return np.random.default_rng(22).normal(size=(30, 2, 3))


@pytest.mark.parametrize("kwargs, message", [
    (dict(Z=np.zeros((30, 3))), "Z must be"),
    (dict(Z=np.zeros((30, 2, 4))), "Z must be"),
    (dict(Z=np.full((30, 2, 3), np.nan)), "non-finite"),
    (dict(n_components=0), "n_components"),
    (dict(n_components=31), "n_components"),
    (dict(lengths=[10, 10]), "lengths"),
    (dict(lengths=[30, 0]), "lengths"),
    (dict(lengths=[40, -10]), "lengths"),
    (dict(init="random"), "init"),
])
def test_fit_validation(kwargs, message):
    args = dict(Z=_small_data(), n_components=2, layout=Layout.euclidean(3))
    args.update(kwargs)
    Z = args.pop("Z")
    with pytest.raises(ValueError, match=message):
        fit_tpgmm(Z, **args)


def test_model_validation():
    layout = Layout.euclidean(3)
    means = np.zeros((2, 2, 3))
    covs = np.broadcast_to(np.eye(3), (2, 2, 3, 3)).copy()
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.5, 0.0]), means, covs, layout)
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.5]), means, covs[:, :1], layout)
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.5]), means, covs, Layout.euclidean(4))
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.6]), means, covs, layout)                   # weights not summing to 1
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.5]), np.full((2, 2, 3), np.nan), covs, layout)
    not_pd = covs.copy()
    not_pd[1, 0, 2, 2] = -1.0
    with pytest.raises(ValueError):
        TPGMM(np.array([0.5, 0.5]), means, not_pd, layout)
    model = TPGMM(np.array([0.5, 0.5]), means, covs, layout)
    with pytest.raises(ValueError):
        model.in_frames([Frame.identity(3)])
    assert (model.n_components, model.n_frames, model.dim) == (2, 2, 3)


@pytest.mark.parametrize("init", ["kbins", "kmeans"])
def test_same_seed_gives_identical_parameters(init):
    Z, _ = sample_demos(true_model(), 4, 50, np.random.default_rng(23))
    a = fit_tpgmm(Z, 3, Layout.euclidean(3), lengths=[50] * 4, init=init, seed=42)
    b = fit_tpgmm(Z, 3, Layout.euclidean(3), lengths=[50] * 4, init=init, seed=42)
    np.testing.assert_array_equal(a.model.weights, b.model.weights)
    np.testing.assert_array_equal(a.model.means, b.model.means)
    np.testing.assert_array_equal(a.model.covariances, b.model.covariances)
    np.testing.assert_array_equal(a.trace.objective, b.trace.objective)


def test_product_signs_follow_the_tightest_frame_not_frame_zero():
    """Frame 0 knows nothing of the orientation; its sign must not decide how the others combine."""
    layout = Layout.pose_and(0)
    r1 = Rotation.from_euler("z", 0.50).as_quat()
    r2 = Rotation.from_euler("z", 0.51).as_quat()
    # q0 is nearly orthogonal to both (a rotation about 180 deg away), on r1's side of r2's.
    axis = Rotation.from_euler("z", 0.505).as_quat()
    q0 = np.array([0.0, 0.0, -axis[3], axis[2]])        # orthogonal to axis: r1 . q0 ~ -r2 . q0
    assert (r1 @ q0) * (r2 @ q0) < 0
    means = np.array([[np.r_[0.0, 0.0, 0.0, q0], np.r_[0.0, 0.0, 0.0, r1], np.r_[0.0, 0.0, 0.0, r2]]])
    loose, tight = np.diag([1.0] * 3 + [0.5] * 4), np.diag([1e-4] * 3 + [1e-4] * 4)
    model = TPGMM(np.ones(1), means, np.array([[loose, tight, tight]]), layout)
    gmm = model.in_frames([Frame.identity(7)] * 3)
    q = gmm.means[0, 3:] / np.linalg.norm(gmm.means[0, 3:])
    assert abs(q @ axis) > np.cos(np.radians(1.0) / 2)   # between r1 and r2, as a rotation


def test_em_with_two_pose_blocks_is_monotone_and_sign_invariant():
    """An end-effector and an object pose in one state: correlated blocks, exact sign patterns."""
    rng = np.random.default_rng(21)
    layout = Layout(15, (0, 8))
    n = 300
    yaw = rng.uniform(-np.pi, np.pi, n)                    # the object's yaw, anywhere
    grasp = Rotation.from_euler("z", yaw[:, None]) * Rotation.from_euler("x", np.pi)
    x = np.zeros((n, 15))
    x[:, 0:3] = rng.normal(0.0, 0.01, (n, 3))
    x[:, 3:7] = grasp.as_quat()                            # the tool follows the object's yaw
    x[:, 7] = rng.uniform(0.0, 0.08, n)
    x[:, 8:11] = rng.normal(0.0, 0.01, (n, 3))
    x[:, 11:15] = Rotation.from_euler("z", yaw[:, None]).as_quat()
    x[rng.random(n) < 0.5, 3:7] *= -1                      # arbitrary signs, as sensors give them
    x[rng.random(n) < 0.5, 11:15] *= -1
    Z = x[:, None, :]
    fit = fit_tpgmm(Z, 3, layout, init="kmeans", seed=2)
    obj = fit.trace.objective
    assert np.all(np.diff(obj) >= -1e-9 * np.abs(obj[1:]))
    assert fit.model.log_likelihood(Z).sum() == pytest.approx(fit.trace.log_likelihood[-1], rel=1e-9)
    flipped = Z.copy()
    flipped[::2, :, 3:7] *= -1
    flipped[::3, :, 11:15] *= -1
    np.testing.assert_allclose(fit.model.log_likelihood(flipped), fit.model.log_likelihood(Z),
                               rtol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_component_products_are_the_mixtures_components(seed):
    """product_in_frames gives every component of in_frames (means up to the quaternion's sign,
    precisions) for new pose frames, shared or one set per component."""
    rng = np.random.default_rng(seed)
    layout, xs, frame_poses = pose_demos(rng)
    model = fit_tpgmm(local_data(xs, frame_poses, layout), 3, layout, seed=seed).model
    per_component = [[Frame.from_pose(random_pose(rng), layout) for _ in range(2)]
                     for _ in range(model.n_components)]
    A = np.array([[f.A for f in frames] for frames in per_component])
    b = np.array([[f.b for f in frames] for frames in per_component])
    def products(A, b):
        k = model.n_components
        A, b = np.broadcast_to(A, (k, *A.shape[-3:])), np.broadcast_to(b, (k, *b.shape[-2:]))
        return product_in_frames(A, b, model.means, model.local_precisions, model.sign_references, layout)

    shared = products(A[0], b[0])
    own = products(A, b)
    for k in range(model.n_components):
        for (means, precs), frames in ((shared, per_component[0]), (own, per_component[k])):
            gmm = model.in_frames(frames)
            mean, prec = means[k], precs[k]
            sign = np.sign(mean[6]) if mean[6] != 0 else 1.0     # in_frames makes qw >= 0
            flip = layout.quaternion_flip(0) if sign < 0 else np.ones(layout.dim)
            np.testing.assert_allclose(mean * flip, gmm.means[k], atol=1e-10)
            np.testing.assert_allclose(prec * np.outer(flip, flip), gmm.precisions[k], rtol=1e-9, atol=1e-8)
