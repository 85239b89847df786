"""End to end through the models: demonstrations -> TP-HSMM -> stays -> LQT, in unseen frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp as scipy_logsumexp

from skillcell.models.gaussians import logsumexp
from skillcell.models.hsmm import fit_tphsmm
from skillcell.models.lqt import lqt_recursive, stepwise_targets
from skillcell.models.synthetic import LAYOUT, demonstrate, demonstrations, random_frame_poses
from skillcell.models.tpgmm import fit_tpgmm


@pytest.fixture(scope="module")
def skill():
    demos = demonstrations(8, 50, seed=11)
    return fit_tphsmm([d.local() for d in demos], 8, LAYOUT, seed=11)


def test_learned_skill_is_left_to_right_in_time(skill):
    chain = skill.model.chain
    order = [s.component for s in chain.most_likely_segments()]
    assert len(order) == 8 and len(set(order)) == 8      # every component visited once
    starts = [np.flatnonzero(lab == k)[0] for lab in skill.labels for k in order]
    assert np.all(np.diff(np.reshape(starts, (len(skill.labels), 8)), axis=1) > 0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_skill_is_reproduced_in_unseen_frames(skill, seed):
    rng = np.random.default_rng(100 + seed)
    truth = demonstrate(random_frame_poses(rng), 50, rng, noise=0.0)
    gmm, stays = skill.model.future_segments(truth.x[0], truth.frames)
    means, covs = stepwise_targets(gmm, stays)
    traj = lqt_recursive(truth.x[0], means, covs, LAYOUT, dt=0.1)
    assert abs(len(traj.x) - 50) <= 5
    assert np.linalg.norm(traj.x[-1, :3] - truth.x[-1, :3]) < 0.005   # 5 mm at the goal
    grasp = np.argmin(traj.x[:, 2])       # lowest point: at the object, gripper still open
    obj = truth.frame_poses[1, :3]
    assert np.linalg.norm(traj.x[grasp, :2] - obj[:2]) < 0.01
    assert traj.x[-1, 7] < 0.01           # gripper closed at the end
    q_end, q_true = traj.x[-1, 3:7], truth.x[-1, 3:7]
    assert abs(q_end @ q_true) > np.cos(np.radians(3) / 2)   # within 3 degrees


def _path_angle(q: np.ndarray) -> float:
    """Total rotation [rad] along a quaternion sequence (T, 4)."""
    dots = np.abs(np.sum(q[1:] * q[:-1], axis=1))
    return float(np.sum(2 * np.arccos(np.clip(dots, 0.0, 1.0))))


def test_reproduced_orientation_is_continuous_and_turns_the_short_way(skill):
    """A top-down tool has qw = 0, and yaw targets spread over +-pi: no sign jumps, no unwinding."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        truth = demonstrate(random_frame_poses(rng), 50, rng, noise=0.0)
        gmm, stays = skill.model.future_segments(truth.x[0], truth.frames)
        means, covs = stepwise_targets(gmm, stays)
        q = lqt_recursive(truth.x[0], means, covs, LAYOUT, dt=0.1).x[:, 3:7]
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
        assert _path_angle(q) < 1.5 * _path_angle(truth.x[:, 3:7]) + 0.3


@pytest.mark.parametrize("n_demos, n_steps, k, seed", [(4, 30, 5, 5), (10, 60, 8, 0)])
def test_em_fits_the_likelihood_the_model_evaluates(n_demos, n_steps, k, seed):
    """EM's quaternion signs are the model's: its log-likelihood and posteriors are the model's."""
    demos = demonstrations(n_demos, n_steps, seed=seed)
    Z = np.concatenate([d.local() for d in demos])
    fit = fit_tpgmm(Z, k, LAYOUT, lengths=[n_steps] * n_demos)
    assert fit.model.log_likelihood(Z).sum() == pytest.approx(fit.trace.log_likelihood[-1],
                                                              rel=1e-9)
    posterior = np.exp(fit.model.component_log_likelihood(Z) + np.log(fit.model.weights)
                       - fit.model.log_likelihood(Z)[:, None])
    np.testing.assert_allclose(posterior, fit.responsibilities, atol=1e-6)
    # q and -q in the data are the same rotation to the fitted model
    flipped = Z.copy()
    flipped[::3, :, 3:7] *= -1
    np.testing.assert_allclose(fit.model.log_likelihood(flipped), fit.model.log_likelihood(Z),
                               rtol=1e-10)


def test_logsumexp_matches_scipy_including_infinities():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 300, (6, 9))
    a[1] = -np.inf
    a[2, :4] = -np.inf
    for axis in (0, 1):
        assert np.allclose(logsumexp(a, axis=axis), scipy_logsumexp(a, axis=axis))
    assert logsumexp(a, axis=1, keepdims=True).shape == (6, 1)
