"""Hidden semi-Markov dynamics over mixture components, and the TP-HSMM (paper eq. 2).

A :class:`SemiMarkovChain` says in which component a skill starts (``initial``), how long it
stays in each (a Gaussian duration in time steps, discretised to ``1..max_duration``), where it
goes next (``transition``, no self-loops: staying is the duration's job) and how likely it is to
end when it leaves a component (``exit``; each row of ``[transition | exit]`` sums to one).
Everything is stored and computed as log-probabilities.

A :class:`TPHSMM` pairs such a chain with a :class:`~skillcell.models.tpgmm.TPGMM` whose
components are the states. It is learned from demonstrations: EM fits the TP-GMM, each time step
is labelled with its most responsible component, and the runs of equal labels give the
initial, transition, exit and duration statistics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.stats import norm

from skillcell.models import gaussians as G
from skillcell.models.frames import Frame, Layout, align_hemisphere
from skillcell.models.gaussians import logsumexp, safe_log
from skillcell.models.gmm import GMM
from skillcell.models.tpgmm import (
    TPGMM,
    CentredData,
    EMTrace,
    TPGMMFit,
    covariance_log_prior,
    fit_tpgmm,
)


@dataclass(frozen=True)
class Segment:
    """One stay in a component: ``component`` index for ``duration`` time steps."""

    component: int
    duration: int


@dataclass(frozen=True, eq=False)
class StayPosteriors:
    """Expected statistics of one demonstration's stays (:meth:`SemiMarkovChain.posteriors`).

    log_likelihood : log P(the demonstration) (nats).
    occupancy : ``(T, K)`` P(in k at step t).
    initial, exits : ``(K,)`` P(the first stay is in k), P(the last stay is in k).
    transitions : ``(K, K)`` expected number of moves from ``h`` to ``k``.
    durations : ``(K, max_duration)`` expected number of stays in k of 1..max_duration steps.
    """

    log_likelihood: float
    occupancy: np.ndarray
    initial: np.ndarray
    transitions: np.ndarray
    exits: np.ndarray
    durations: np.ndarray


@dataclass(frozen=True, eq=False)
class SemiMarkovChain:
    """Semi-Markov dynamics of ``K`` components.

    log_initial : ``(K,)`` log-probability of starting in each component.
    log_transition : ``(K, K)`` log-probability of going from ``h`` to ``k`` on leaving ``h``.
    log_exit : ``(K,)`` log-probability that the skill ends on leaving a component.
    duration_mean, duration_std : ``(K,)`` Gaussian stay durations, in time steps.
    max_duration : longest stay considered, in time steps.
    """

    log_initial: np.ndarray
    log_transition: np.ndarray
    log_exit: np.ndarray
    duration_mean: np.ndarray
    duration_std: np.ndarray
    max_duration: int

    def __post_init__(self) -> None:
        k = len(self.log_initial)
        for name in ("log_initial", "log_exit", "duration_mean", "duration_std"):
            if np.shape(getattr(self, name)) != (k,):
                raise ValueError(f"{name} must have shape ({k},), got {np.shape(getattr(self, name))}")
        if self.log_transition.shape != (k, k):
            raise ValueError(f"log_transition must have shape ({k}, {k}), got {self.log_transition.shape}")
        for name in ("log_initial", "log_transition", "log_exit"):
            a = getattr(self, name)
            if np.isnan(a).any() or (a > 1e-12).any():
                raise ValueError(f"{name} must be log-probabilities (<= 0, -inf allowed, no NaN)")
        if np.any(np.isfinite(np.diag(self.log_transition))):
            raise ValueError("self-transitions must be impossible: stays are durations")
        if not (np.isfinite(self.duration_mean).all() and np.isfinite(self.duration_std).all()
                and np.all(self.duration_std > 0)):
            raise ValueError("durations need finite means and positive finite standard deviations")
        if not isinstance(self.max_duration, int | np.integer) or self.max_duration < 1:
            raise ValueError(f"max_duration must be an integer >= 1, got {self.max_duration!r}")
        if abs(logsumexp(self.log_initial)) > 1e-9:
            raise ValueError("initial probabilities must sum to 1")
        leave = logsumexp(np.column_stack([self.log_transition, self.log_exit]), axis=1)
        if np.any(np.isfinite(leave) & (np.abs(leave) > 1e-9)):
            raise ValueError("each row of [transition | exit] must sum to 1 (or 0 if never left)")

    @property
    def n_components(self) -> int:
        return len(self.log_initial)

    @cached_property
    def log_duration_pmf(self) -> np.ndarray:
        """``(K, max_duration)`` log P(stay = d) for d = 1..max_duration (a discretised Gaussian)."""
        d = np.arange(1, self.max_duration + 1)
        logp = norm.logpdf(d[None, :], self.duration_mean[:, None], self.duration_std[:, None])
        return logp - logsumexp(logp, axis=1, keepdims=True)

    @cached_property
    def log_duration_survival(self) -> np.ndarray:
        """``(K, max_duration)`` log P(stay >= d) for d = 1..max_duration."""
        return _log_survival(self.log_duration_pmf)

    def forward(self, horizon: int, log_obs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The forward variables over ``horizon`` steps, optionally with observations.

        Parameters
        ----------
        horizon : number of time steps ``T``.
        log_obs : ``(T_obs, K)`` log-likelihood of the observation at each of the first ``T_obs``
            steps under each component (``T_obs <= T``); later steps are unobserved. ``None``:
            no observation at all (pure prediction from the initial distribution).

        Returns
        -------
        log_end : ``(T, K)`` log P(a stay in k ends at t, observations up to t).
        log_occupancy : ``(T, K)`` log P(in k at t, observations up to t); normalised over k it
            is the filtered (then predicted) component activation.
        """
        _, log_end, log_occ, _ = self._forward_pass(horizon, log_obs)
        return log_end, log_occ

    def _forward_pass(self, horizon: int, log_obs: np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _WindowSums]:
        """``log_start`` (a stay in k starts at t), ``log_end``, ``log_occupancy`` (T, K), and the
        observation log-likelihoods as :class:`_WindowSums`."""
        k, dmax = self.n_components, self.max_duration
        b = np.zeros((horizon, k))
        if log_obs is not None:
            log_obs = np.atleast_2d(log_obs)
            if log_obs.shape[1] != k or len(log_obs) > horizon:
                raise ValueError(f"log_obs must be (T_obs <= {horizon}, {k}), got {log_obs.shape}")
            b[:len(log_obs)] = log_obs
        window = _WindowSums(b)
        log_start = np.full((horizon, k), -np.inf)
        log_end = np.full((horizon, k), -np.inf)
        log_occ = np.full((horizon, k), -np.inf)
        log_start[0] = self.log_initial
        for t in range(horizon):
            if t > 0:
                log_start[t] = logsumexp(log_end[t - 1][:, None] + self.log_transition, axis=0)
            n = min(dmax, t + 1)
            s = t - np.arange(n)                                 # start step of a stay of d=1..n
            obs = window.between(s, t + 1)                       # (n, K) observations of the stay
            log_end[t] = logsumexp(log_start[s] + obs + self.log_duration_pmf[:, :n].T, axis=0)
            log_occ[t] = logsumexp(log_start[s] + obs + self.log_duration_survival[:, :n].T, axis=0)
        return log_start, log_end, log_occ, window

    def posteriors(self, log_obs: np.ndarray) -> StayPosteriors:
        """What a complete demonstration says about its stays (the E-step of HSMM EM).

        ``log_obs`` (T, K): log-likelihood of each step under each component. The skill starts
        at step 0 and ends (leaves its last component with ``log_exit``) after step ``T - 1``.
        Forward variables as in :meth:`forward`; the backward ones are ``Be[t, k]``, log P(the
        steps after t, the end | a stay in k ends at t), and ``Bs[t, k]``, log P(steps t..T-1,
        the end | a stay in k starts at t).
        """
        log_obs = np.atleast_2d(np.asarray(log_obs, dtype=float))
        horizon, k, dmax = len(log_obs), self.n_components, self.max_duration
        if log_obs.shape != (horizon, k) or horizon == 0:
            raise ValueError(f"log_obs must be (T >= 1, {k}), got {log_obs.shape}")
        log_start, log_end, _, window = self._forward_pass(horizon, log_obs)
        total = float(logsumexp(log_end[-1] + self.log_exit))
        if not np.isfinite(total):
            raise ValueError(f"no sequence of stays explains the {horizon} steps and ends "
                             "the skill")
        be = np.full((horizon, k), -np.inf)
        bs = np.full((horizon, k), -np.inf)
        stay = np.full((horizon, dmax, k), -np.inf)   # [t, d - 1]: a stay of d steps from t, on
        be[-1] = self.log_exit
        for t in range(horizon - 1, -1, -1):
            n = min(dmax, horizon - t)
            d = np.arange(1, n + 1)
            stay[t, :n] = self.log_duration_pmf[:, :n].T + window.between(t, t + d) + be[t + d - 1]
            bs[t] = logsumexp(stay[t, :n], axis=0)
            if t > 0:
                be[t - 1] = logsumexp(self.log_transition + bs[t], axis=1)
        p_start = np.exp(log_start + bs - total)
        p_end = np.exp(log_end + be - total)
        ended_before = np.vstack([np.zeros((1, k)), np.cumsum(p_end, axis=0)[:-1]])
        occupancy = np.clip(np.cumsum(p_start, axis=0) - ended_before, 0.0, 1.0)
        trans = logsumexp(log_end[:-1, :, None] + self.log_transition + bs[1:, None, :], axis=0)
        durations = logsumexp(log_start[:, None, :] + stay, axis=0).T       # (K, dmax)
        return StayPosteriors(total, occupancy, p_start[0], np.exp(trans - total), p_end[-1],
                              np.exp(durations - total))

    def current_stay(self, log_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where a running skill is, from the observations of all its steps so far.

        Parameters
        ----------
        log_obs : ``(T, K)`` log-likelihood of each observed step under each component, from
            the skill's first step to now (the last row).

        Returns
        -------
        log_prior : ``(K,)`` log P(in k now | observations), normalised.
        log_remaining : ``(K, max_duration)`` log P(the current stay lasts r more steps, now
            included | in k now), r = 1..max_duration: the duration model conditioned on the
            time already spent in k, averaged over when that stay began.

        A current stay may have outlasted ``max_duration`` (a slow or stalled execution): it
        keeps the probability of lasting ``max_duration`` and is expected to end now (r = 1).
        Earlier stays must fit the duration model.
        """
        log_obs = np.atleast_2d(np.asarray(log_obs, dtype=float))
        if log_obs.ndim != 2 or log_obs.shape[1] != self.n_components or len(log_obs) == 0:
            raise ValueError(f"log_obs must be (T >= 1, {self.n_components}), got {log_obs.shape}")
        if np.isnan(log_obs).any():
            raise ValueError("log_obs contains NaN")
        horizon, dmax = len(log_obs), self.max_duration
        log_start, _, _, window = self._forward_pass(horizon, log_obs)
        e = np.arange(1, horizon + 1)                           # steps spent in the stay, now included
        s = horizon - e                                          # when it began
        capped = np.minimum(e, dmax)
        surv = self.log_duration_survival[:, capped - 1].T       # (T, K): P(D >= e), held past dmax
        w = log_start[s] + window.between(s, horizon) + surv     # (T, K): in k since s, still in
        log_prior = logsumexp(w, axis=0)
        total = logsumexp(log_prior)
        if not np.isfinite(total):
            raise ValueError(f"no sequence of stays explains the {horizon} observed steps (stays "
                             f"before the current one last at most {dmax} steps)")
        # P(r more | in k for e steps) = P(D = e - 1 + r) / P(D >= e); an overrun ends now
        pmf = np.concatenate([self.log_duration_pmf, np.full((self.n_components, dmax), -np.inf)], 1)
        r = np.arange(1, dmax + 1)
        cond = pmf[:, np.minimum(e[:, None] + r[None] - 2, 2 * dmax - 1)] - surv.T[:, :, None]
        overdue = np.where(r == 1, 0.0, -np.inf)
        cond = np.where((e > dmax)[None, :, None], overdue, cond)   # (K, T, dmax)
        with np.errstate(invalid="ignore"):                      # rows of impossible components
            log_rem = logsumexp((w - log_prior).T[:, :, None] + cond, axis=1)
        log_rem = np.where(np.isnan(log_rem), -np.inf, log_rem)
        log_rem = np.where(np.isfinite(log_prior)[:, None], log_rem, self.log_duration_pmf)
        return log_prior - total, log_rem

    def most_likely_segments(self, log_obs_now: np.ndarray | None = None, *,
                             log_prior: np.ndarray | None = None,
                             log_first_duration: np.ndarray | None = None,
                             horizon: int | None = None) -> list[Segment]:
        """The most likely sequence of stays from now on (explicit-duration Viterbi).

        Parameters
        ----------
        log_obs_now : ``(K,)`` log-likelihood of the current observation under each component;
            it weighs the first stay. ``None``: no observation.
        log_prior : ``(K,)`` log-prior of the current component; defaults to ``log_initial``
            (the skill is about to start).
        log_first_duration : ``(K, max_duration)`` log-probability of the first (current)
            stay's duration; defaults to the duration model. :meth:`current_stay` gives both for
            a running skill.
        horizon : ``None``: the stays run until the skill ends (leaves a component with
            ``log_exit``). An integer: the stays fill exactly this many steps, either because
            the last is cut short by the horizon, or because the skill ends earlier and its
            last component is held for the rest (that stay is then longer than its duration
            model says). The more likely of the two is returned.
        """
        k = self.n_components
        start = self.log_initial if log_prior is None else np.asarray(log_prior, dtype=float)
        if log_obs_now is not None:
            start = start + np.asarray(log_obs_now, dtype=float)
        if start.shape != (k,):
            raise ValueError(f"log_obs_now and log_prior must have shape ({k},)")
        if log_first_duration is not None and np.shape(log_first_duration) != (k, self.max_duration):
            raise ValueError(f"log_first_duration must have shape ({k}, {self.max_duration}), "
                             f"got {np.shape(log_first_duration)}")
        if horizon is None:
            t_max = max(int(np.sum(np.ceil(self.duration_mean + 3 * self.duration_std))),
                        self.max_duration)
        elif horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        else:
            t_max = int(horizon)
        first = self.log_duration_pmf if log_first_duration is None else log_first_duration
        # delta[t, j]: best log-probability of complete stays covering steps [0, t), the last in j
        delta = np.full((t_max + 1, k), -np.inf)
        back_d = np.zeros((t_max + 1, k), dtype=int)
        back_i = np.full((t_max + 1, k), -1)
        for t in range(1, t_max + 1):
            delta[t], back_d[t], back_i[t] = self._stays_ending_at(
                t, delta, start, self.log_duration_pmf, first)
        ends = delta[1:] + self.log_exit                  # the skill ends after step t - 1
        t_end, j = np.unravel_index(np.argmax(ends), ends.shape)
        t_end, j, best = int(t_end) + 1, int(j), ends[t_end, j]
        if horizon is not None:
            cut, cut_d, cut_i = self._stays_ending_at(
                t_max, delta, start, self.log_duration_survival, _log_survival(first))
            jc = int(np.argmax(cut))
            if cut[jc] > best:                            # the horizon cuts the last stay short
                best = cut[jc]
                back_d, back_i = back_d.copy(), back_i.copy()
                back_d[t_max, jc], back_i[t_max, jc] = cut_d[jc], cut_i[jc]
                t_end, j = t_max, jc
        if not np.isfinite(best):
            raise ValueError("no sequence of stays reaches the end of the skill" if horizon is None
                             else f"no sequence of stays fills a horizon of {horizon} steps")
        segments = []
        t = t_end
        while t > 0:
            d, i = int(back_d[t, j]), int(back_i[t, j])
            segments.append(Segment(j, d))
            t, j = t - d, i
        segments.reverse()
        if horizon is not None and t_end < t_max:         # ended early: hold the last component
            last = segments[-1]
            segments[-1] = Segment(last.component, last.duration + t_max - t_end)
        return segments

    def _stays_ending_at(self, t: int, delta: np.ndarray, start: np.ndarray, log_dur: np.ndarray,
                         log_first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Best score ``(K,)`` of a stay in each component ending at step ``t`` (exclusive),
        with its duration and predecessor; ``log_dur`` (K, max_duration) scores the stay, or
        ``log_first`` if it is the first."""
        k = self.n_components
        n = min(self.max_duration, t)
        d = np.arange(1, n + 1)
        # a stay of d steps in j ending at t follows a stay in i ending at t - d ...
        cand = delta[t - d][:, :, None] + self.log_transition[None]      # (n, K_i, K_j)
        best_i = cand.argmax(axis=1)                                     # (n, K_j)
        score = np.take_along_axis(cand, best_i[:, None, :], axis=1)[:, 0]
        score = score + log_dur[:, :n].T
        if t <= self.max_duration:  # ... or is the first stay (delta[0] is -inf: no transition)
            score[t - 1] = start + log_first[:, t - 1]
            best_i[t - 1] = -1
        best_d = score.argmax(axis=0)
        cols = np.arange(k)
        return score[best_d, cols], best_d + 1, best_i[best_d, cols]


def _log_survival(log_pmf: np.ndarray) -> np.ndarray:
    """``(K, n)`` log P(stay >= d) from a log pmf over d = 1..n (clipped at 0 for rounding)."""
    return np.minimum(np.logaddexp.accumulate(log_pmf[:, ::-1], axis=1)[:, ::-1], 0.0)


class _WindowSums:
    """Sums of per-step log-likelihoods ``b`` (T, K) over windows of steps, ``-inf`` included.

    Prefix sums make each window O(1); the ``-inf`` entries are counted apart so that a window
    holding one is ``-inf`` instead of ``-inf - -inf = nan``.
    """

    def __init__(self, b: np.ndarray) -> None:
        impossible = np.isneginf(b)
        zero = np.zeros((1, b.shape[1]))
        self._sum = np.vstack([zero, np.cumsum(np.where(impossible, 0.0, b), axis=0)])
        self._impossible = np.vstack([zero, np.cumsum(impossible, axis=0)])

    def between(self, start: np.ndarray | int, stop: np.ndarray | int) -> np.ndarray:
        """``(n, K)`` sums of ``b[start_i:stop_i]``, ``start`` or ``stop`` broadcast."""
        total = self._sum[stop] - self._sum[start]
        return np.where(self._impossible[stop] - self._impossible[start] > 0, -np.inf, total)


def fit_semi_markov(label_sequences: Sequence[np.ndarray], n_components: int, *,
                    duration_prior_var: float = 1.0, max_duration: int | None = None
                    ) -> SemiMarkovChain:
    """Semi-Markov statistics from component labels, one integer array per demonstration.

    Durations get the same kind of prior as covariances: one pseudo-stay of variance
    ``duration_prior_var`` (steps^2), so a component seen once still has a spread. A component
    no label uses is never entered: initial probability 0, a row of zeros, stays of 1 +- 1.
    """
    k = n_components
    init = np.zeros(k)
    trans = np.zeros((k, k))
    exit_ = np.zeros(k)
    stays: list[list[int]] = [[] for _ in range(k)]
    for labels in label_sequences:
        labels = np.asarray(labels, dtype=int)
        if len(labels) == 0:
            continue
        if labels.min() < 0 or labels.max() >= k:
            raise ValueError(f"labels must be in 0..{k - 1}, got {labels.min()}..{labels.max()}")
        change = np.flatnonzero(np.diff(labels)) + 1
        bounds = np.concatenate([[0], change, [len(labels)]])
        seq = labels[bounds[:-1]]
        init[seq[0]] += 1
        for a, b in zip(seq[:-1], seq[1:], strict=False):
            trans[a, b] += 1
        exit_[seq[-1]] += 1
        for c, d in zip(seq, np.diff(bounds), strict=False):
            stays[c].append(int(d))
    if init.sum() == 0:
        raise ValueError("no labelled demonstration to learn from")
    leave = trans.sum(axis=1) + exit_
    row = np.where(leave > 0, leave, 1.0)
    mean = np.array([np.mean(s) if s else 1.0 for s in stays])
    var = np.array([(np.sum((np.asarray(s) - m) ** 2) + duration_prior_var) / (len(s) + 1)
                    for s, m in zip(stays, mean, strict=False)])
    std = np.sqrt(var)
    if max_duration is None:
        longest = max((max(st) for st in stays if st), default=1)
        max_duration = max(int(np.ceil(np.max(mean + 4 * std))), longest)
    log_trans = safe_log(trans / row[:, None])
    np.fill_diagonal(log_trans, -np.inf)
    return SemiMarkovChain(safe_log(init / init.sum()), log_trans, safe_log(exit_ / row), mean, std,
                           max_duration)


@dataclass(frozen=True, eq=False)
class TPHSMM:
    """A task-parameterised HSMM: TP-GMM components with semi-Markov dynamics (paper eq. 2)."""

    tpgmm: TPGMM
    chain: SemiMarkovChain

    def __post_init__(self) -> None:
        if self.tpgmm.n_components != self.chain.n_components:
            raise ValueError("TP-GMM and semi-Markov chain disagree on the number of components")

    @property
    def layout(self) -> Layout:
        return self.tpgmm.layout

    def in_frames(self, frames: Sequence[Frame]) -> GMM:
        """The components in the world for new task parameters."""
        return self.tpgmm.in_frames(frames)

    def future_segments(self, x_now: np.ndarray, frames: Sequence[Frame], *,
                        x_past: np.ndarray | None = None, horizon: int | None = None
                        ) -> tuple[GMM, list[Segment]]:
        """The world GMM and the most likely stays from the current state ``x_now`` (D,) on.

        Without ``x_past`` the skill is about to start at ``x_now``. With ``x_past`` (T, D), the
        states of this execution so far (its first step first, ``x_now`` excluded), the current
        component and the rest of its stay are inferred from the whole observed trajectory
        (:meth:`SemiMarkovChain.current_stay`). ``horizon`` as in
        :meth:`SemiMarkovChain.most_likely_segments`.
        """
        gmm = self.in_frames(frames)
        x_now = np.asarray(x_now, dtype=float)[None]
        if x_past is None:
            log_obs = gmm.component_log_pdf(x_now)[0]
            return gmm, self.chain.most_likely_segments(log_obs, horizon=horizon)
        x_past = np.asarray(x_past, dtype=float)
        if x_past.ndim != 2 or x_past.shape[1] != self.layout.dim:
            raise ValueError(f"x_past must be (T, {self.layout.dim}), got {x_past.shape}")
        observed = np.vstack([x_past, x_now])
        prior, remaining = self.chain.current_stay(gmm.component_log_pdf(observed))
        return gmm, self.chain.most_likely_segments(log_prior=prior, log_first_duration=remaining,
                                                    horizon=horizon)


@dataclass(frozen=True)
class TPHSMMFit:
    model: TPHSMM
    tpgmm_fit: TPGMMFit
    labels: list[np.ndarray]  # most responsible component of each step, per demonstration


def fit_tphsmm(demos: Sequence[np.ndarray], n_components: int, layout: Layout, *,
               duration_prior_var: float = 1.0, max_duration: int | None = None,
               segmentation: str = "em", hsmm_iter: int = 100, hsmm_tol: float = 1e-4,
               **tpgmm_options) -> TPHSMMFit:
    """Learn a TP-HSMM from demonstrations, each ``(T_m, P, D)`` in local frame coordinates.

    ``segmentation`` says which samples a component holds. ``"em"``: EM over all samples
    (``init`` defaults to ``"kbins"``, which orders the components along time), then each sample
    goes to its most responsible component. ``"time"``: component k holds the k-th of
    ``n_components`` equal stretches of time of every demonstration, a left-to-right model whose
    components never mix the start of one demonstration with the end of another, however much
    they vary in between (EM would, and its chain then learns shortcuts). ``"hsmm"``: from
    ``"time"``, EM of the whole HSMM (paper eq. 2; Yu 2010): the E-step weighs every sequence
    of stays of each demonstration (:meth:`SemiMarkovChain.posteriors`), the M-step refits
    the Gaussians to the expected occupancies, and the initial, transition, exit and
    duration statistics to the expected stays, for at most ``hsmm_iter`` iterations, until the
    penalised log-likelihood gains less than ``hsmm_tol`` nats per step; the model stays
    left-to-right (EM keeps impossible moves impossible) and its stays find their own lengths.
    ``duration_prior_var`` and ``max_duration`` go to :func:`fit_semi_markov`;
    ``tpgmm_options`` to :func:`~skillcell.models.tpgmm.fit_tpgmm`.
    """
    if segmentation not in ("em", "time", "hsmm"):
        raise ValueError(f"segmentation must be 'em', 'time' or 'hsmm', got {segmentation!r}")
    demos = [np.asarray(z, dtype=float) for z in demos]
    if not demos:
        raise ValueError("no demonstration to learn from")
    for m, z in enumerate(demos):
        if z.ndim != 3 or z.shape[1:] != demos[0].shape[1:] or z.shape[2] != layout.dim:
            raise ValueError(f"demonstration {m} has shape {z.shape}; all must be "
                             f"(T, {demos[0].shape[1]}, {layout.dim})")
        if len(z) == 0:
            raise ValueError(f"demonstration {m} is empty")
        bad = np.flatnonzero(~np.isfinite(z).all(axis=(1, 2)))
        if len(bad):
            raise ValueError(f"demonstration {m} has non-finite values at step {bad[0]}")
    lengths = [len(z) for z in demos]
    if segmentation in ("time", "hsmm"):
        if min(lengths) < n_components:
            raise ValueError(f"a demonstration of {min(lengths)} steps cannot be cut into "
                             f"{n_components} stretches of time")
        tpgmm_options.update(init="kbins", max_iter=0)
    fit = fit_tpgmm(np.concatenate(demos), n_components, layout, lengths=lengths, **tpgmm_options)
    if segmentation == "em":
        labels = np.split(fit.responsibilities.argmax(axis=1), np.cumsum(lengths)[:-1])
    else:
        labels = [np.minimum(np.arange(t) * n_components // t, n_components - 1) for t in lengths]
    if segmentation == "hsmm":
        chain = fit_semi_markov(labels, n_components, duration_prior_var=duration_prior_var,
                                max_duration=max(lengths) - n_components + 1)
        reg = tpgmm_options.get("reg_covar", 1e-6)
        return _hsmm_em(demos, fit.model, chain, reg, duration_prior_var, max_duration,
                        hsmm_iter, hsmm_tol)
    chain = fit_semi_markov(labels, n_components, duration_prior_var=duration_prior_var,
                            max_duration=max_duration)
    return TPHSMMFit(TPHSMM(fit.model, chain), fit, labels)


def _hsmm_em(demos: list[np.ndarray], tpgmm: TPGMM, chain: SemiMarkovChain,
             reg_covar: float | np.ndarray, duration_prior_var: float, max_duration: int | None,
             max_iter: int, tol: float) -> TPHSMMFit:
    """EM of a TP-HSMM from a first model (see :func:`fit_tphsmm`, ``"hsmm"``). The chain's
    ``max_duration`` bounds the stays during EM; the result's is ``max_duration`` or, if
    ``None``, the longest stay its durations make likely (mean + 4 std)."""
    layout, p = tpgmm.layout, tpgmm.n_frames
    Z = np.concatenate(demos)
    Z = np.stack([align_hemisphere(Z[:, f], layout) for f in range(p)], axis=1)
    bounds = np.cumsum([len(z) for z in demos])[:-1]
    reg = np.broadcast_to(np.asarray(reg_covar, dtype=float), (layout.dim,))
    data = CentredData(Z, layout)
    weights, means, covs = tpgmm.weights, tpgmm.means - data.centre, tpgmm.covariances
    objective, data_ll, best = [], [], None
    converged = False
    for it in range(max_iter + 1):
        lc, inv_l = G.cholesky_with_inverse(covs)
        log_lik, diff = data.e_step(means, lc, inv_l)
        posts = [chain.posteriors(b) for b in np.split(log_lik, bounds)]
        data_ll.append(sum(q.log_likelihood for q in posts))
        objective.append(data_ll[-1] + covariance_log_prior(lc, inv_l, reg))
        if best is None or objective[-1] > best[0]:
            best = (objective[-1], weights, means, covs, chain, posts)
        # the duration update fits a Gaussian, not the truncated discrete law: not exactly an
        # M-step, so the objective may stall or dip; the best iteration is kept
        if it > 0 and objective[-1] - objective[-2] < tol * len(Z):
            converged = True
            break
        if it == max_iter:
            break
        occupancy = np.concatenate([q.occupancy for q in posts])
        weights, means, covs = data.m_step(occupancy, diff, reg, means)
        chain = _chain_from_posteriors(posts, chain, duration_prior_var)
    _, weights, means, covs, chain, posts = best
    chain = _for_use(chain, max_duration)
    occupancy = np.concatenate([q.occupancy for q in posts])
    model = TPGMM(weights, data.uncentre(means), covs, layout)
    trace = EMTrace(np.array(objective), np.array(data_ll), converged)
    labels = np.split(occupancy.argmax(axis=1), bounds)
    return TPHSMMFit(TPHSMM(model, chain), TPGMMFit(model, trace, occupancy), labels)


def _for_use(chain: SemiMarkovChain, max_duration: int | None) -> SemiMarkovChain:
    """The chain with ``max_duration`` (``None``: mean + 4 std of its longest stays)."""
    mean, std = chain.duration_mean, chain.duration_std
    if max_duration is None:
        max_duration = max(1, int(np.ceil(np.max(mean + 4 * std))))
    return SemiMarkovChain(chain.log_initial, chain.log_transition, chain.log_exit, mean, std,
                           int(max_duration))


def _chain_from_posteriors(posts: Sequence[StayPosteriors], chain: SemiMarkovChain,
                           duration_prior_var: float) -> SemiMarkovChain:
    """The M-step of the chain from the demonstrations' expected stays; durations get one
    pseudo-stay of variance ``duration_prior_var`` (steps^2), as in :func:`fit_semi_markov`."""
    initial = sum(q.initial for q in posts)
    trans = sum(q.transitions for q in posts)
    exits = sum(q.exits for q in posts)
    stays = sum(q.durations for q in posts)                                # (K, dmax)
    leave = trans.sum(axis=1) + exits
    row = np.where(leave > 0, leave, 1.0)
    log_trans = safe_log(trans / row[:, None])
    np.fill_diagonal(log_trans, -np.inf)
    count = stays.sum(axis=1)
    d = np.arange(1, chain.max_duration + 1)
    mean = np.where(count > 0, stays @ d / np.where(count > 0, count, 1.0), chain.duration_mean)
    var = (np.sum(stays * (d - mean[:, None]) ** 2, axis=1) + duration_prior_var) / (count + 1)
    return SemiMarkovChain(safe_log(initial / initial.sum()), log_trans, safe_log(exits / row),
                           mean, np.sqrt(var), chain.max_duration)


def n_parameters(model: TPHSMM) -> int:
    """Free parameters of a TP-HSMM: weights, each frame's means and covariances, two per
    duration, and the probabilities of the chain that are not zero (less one per row)."""
    k, p, d = model.tpgmm.means.shape
    chain = model.chain
    moves = np.column_stack([chain.log_transition, chain.log_exit])
    free = [np.isfinite(chain.log_initial).sum() - 1]
    free += [np.isfinite(row).sum() - 1 for row in moves if np.isfinite(row).any()]
    return k - 1 + k * p * (d + d * (d + 1) // 2) + 2 * k + int(sum(free))


def bic(fit: TPHSMMFit) -> float:
    """Bayesian information criterion of a fit (nats; lower is better): the steps count as
    samples, the sequence log-likelihood of the demonstrations as the fit."""
    steps = len(fit.tpgmm_fit.responsibilities)
    log_likelihood = float(fit.tpgmm_fit.trace.log_likelihood[-1])
    return n_parameters(fit.model) * np.log(steps) - 2 * log_likelihood


def fit_tphsmm_choosing(demos: Sequence[np.ndarray], candidates: Sequence[int], layout: Layout,
                        **options) -> tuple[TPHSMMFit, dict[int, float]]:
    """The fit of :func:`fit_tphsmm` (``segmentation="hsmm"``) with the component count among
    ``candidates`` of lowest :func:`bic`, and the criterion of each count tried (counts longer
    than the shortest demonstration are skipped). The steps of a demonstration are far from
    independent samples: on the shipped skills the BIC prefers fewer components than reproduce
    the skill best (tools/compare_models.py)."""
    fits = {k: fit_tphsmm(demos, k, layout, segmentation="hsmm", **options)
            for k in candidates if k <= min(len(z) for z in demos)}
    if not fits:
        raise ValueError(f"every candidate count {list(candidates)} exceeds the shortest "
                         "demonstration")
    scores = {k: bic(f) for k, f in fits.items()}
    return fits[min(scores, key=scores.get)], scores
