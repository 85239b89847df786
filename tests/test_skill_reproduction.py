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


def test_em_statistics_match_direct_log_likelihood():
    demos = demonstrations(4, 30, seed=5)
    Z = np.concatenate([d.local() for d in demos])
    fit = fit_tpgmm(Z, 5, LAYOUT, lengths=[30] * 4)
    direct = fit.model.log_likelihood(Z).sum()
    assert direct == pytest.approx(fit.trace.log_likelihood[-1], rel=1e-8)


def test_logsumexp_matches_scipy_including_infinities():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 300, (6, 9))
    a[1] = -np.inf
    a[2, :4] = -np.inf
    for axis in (0, 1):
        assert np.allclose(logsumexp(a, axis=axis), scipy_logsumexp(a, axis=axis))
    assert logsumexp(a, axis=1, keepdims=True).shape == (6, 1)
