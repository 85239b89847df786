"""Compare model-learning choices (issue 22): EM's initialisation of the condition TP-GMMs, and
the trajectory TP-HSMM learned from equal stretches of time or by EM with durations.

(a) init: log-likelihood per sample (nats) after EM from scipy's plain k-means++ seeding
("kmeans", the old default), greedy k-means++ ("kmeans++") and the best of ``--restarts`` runs
from greedy k-means++, on seeded separated synthetic problems (with the true model's figure),
and on the precondition and effect states of the shipped recordings' skills, at the largest
component count the BIC is offered (at least 2) and at the count the BIC picks.

(b) trajectory: leave-one-out over each skill's demonstrations, as tools/bench_holdout.py does:
learn from the others, retrieve from the held-out start in its frames, and compare where the
reference opens or closes the gripper (height dz, horizontal dxy) and where it ends with the
demonstration (mm, median and worst over held-out demonstrations); and the held-out
demonstrations' log-likelihood per step under the model (nats, the HSMM's forward pass).

    python tools/compare_models.py [--part init|trajectory|both] [--cells scrabble-task1 ...]
        [--skills Pi_St Tr_Fl ...] [--synthetic 16] [--restarts 5] [--held-out 12]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.models.synthetic import separated_mixture
from skillcell.models.tpgmm import fit_tpgmm
from skillcell.skills.conditions import (
    DEMOS_PER_COMPONENT,
    condition_data,
    fit_condition,
    state_layout,
)
from skillcell.skills.trajectory import (
    COMPONENT_CHOICES,
    ROBOT,
    TrajectoryModel,
    learn_trajectory,
    observed,
)

ROOT = Path(__file__).resolve().parents[1]
CELLS = ("scrabble-task1", "scrabble-task2", "scrabble-task3", "assembly")


def init_choices(restarts: int) -> list[tuple[str, str, int]]:
    """(column name, init, n_init) of each initialisation compared."""
    return [("kmeans", "kmeans", 1), ("kmeans++", "kmeans++", 1),
            (f"best of {restarts}", "kmeans++", restarts)]


def synthetic_init_table(n_problems: int, restarts: int) -> None:
    choices = init_choices(restarts)
    print(f"(a1) EM initialisation on {n_problems} separated synthetic problems "
          "(8 clusters, 2 frames, 3 dims, 300 samples): log-likelihood per sample, nats")
    print(f"{'seed':>4} {'true':>8}" + "".join(f"{c[0]:>11}" for c in choices))
    rows = []
    for seed in range(n_problems):
        p = separated_mixture(seed)
        lls = [fit_tpgmm(p.Z, 8, p.model.layout, init=init, n_init=r, seed=seed)
               .trace.log_likelihood[-1] / len(p.Z) for _, init, r in choices]
        rows.append(lls)
        print(f"{seed:4d} {p.model.log_likelihood(p.Z).mean():8.3f}"
              + "".join(f"{v:11.3f}" for v in lls))
    _gain_summary(np.array(rows), choices)


def _gain_summary(rows: np.ndarray, choices: list[tuple[str, str, int]]) -> None:
    for c, (name, _, _) in enumerate(choices[1:], start=1):
        gain = rows[:, c] - rows[:, 0]
        print(f"  {name} vs kmeans: better in {np.sum(gain > 0.01)}, worse in "
              f"{np.sum(gain < -0.01)} of {len(rows)} (by more than 0.01); gain mean "
              f"{gain.mean():+.3f}, min {gain.min():+.3f}, max {gain.max():+.3f} nats/sample")


def _held_out(Z: np.ndarray, layout, n_components: int | None, init: str, n_init: int,
              folds: int = 5) -> float:
    """Mean log-likelihood (nats) of each state under the condition model learned without its
    fold (``folds``-fold cross-validation, folds drawn with seed 0)."""
    order = np.random.default_rng(0).permutation(len(Z))
    lls = [fit_condition(Z[np.setdiff1d(order, f)], layout, n_components, init=init,
                         n_init=n_init).log_likelihood(Z[f]) for f in np.array_split(order, folds)]
    return float(np.concatenate(lls).mean())


def skill_init_table(cells: list[str], skills: list[str] | None, restarts: int) -> None:
    """Per skill whose precondition has more than one component (configured, or picked by the
    BIC with some init): training and 5-fold held-out log-likelihood per state, and the count
    chosen. Then, over every skill, the training figure of precondition and effect states at
    K = max(2, N // DEMOS_PER_COMPONENT) (the shipped effects have one component)."""
    choices = init_choices(restarts)
    names = "".join(f"{c[0]:>11}" for c in choices)
    print("\n(a2) EM initialisation on the recordings' precondition states, skills whose model "
          "has a choice of components:\n     log-likelihood per state (nats) on the training "
          "states and held out (5-fold), and the components each picks")
    print(f"{'cell':15s} {'skill':10s} {'N':>4} {'K':>5}   training:{names}   held out:{names}"
          "   K")
    summary: dict[str, list] = {"pre": [], "effect": []}
    single: list[str] = []   # the BIC picks one component whatever the init
    for cell_name in cells:
        cell = load_cell(ROOT / "cells" / f"{cell_name}.yaml")
        configured = cell.precondition_components()
        demos = read_demonstrations(ROOT / "cells" / "demos" / f"{cell_name}.mcap")
        for skill in dict.fromkeys(d.skill for d in demos):
            if skills and skill not in skills:
                continue
            mine = [d for d in demos if d.skill == skill]
            objects = mine[0].objects
            layout = state_layout(len(objects))
            sym = cell.robot.ee_symmetry
            for kind, at, frames in (("pre", 0, (ROBOT, *objects)),
                                     ("effect", -1, tuple(mine[0].frames))):
                Z = condition_data(mine, at, frames, sym)
                summary[kind].append(_forced(Z, layout, choices))
                n_comp = configured.get(skill) if kind == "pre" else 1
                if kind == "effect" or (n_comp is None and len(Z) < 2 * DEMOS_PER_COMPONENT):
                    continue
                models = [fit_condition(Z, layout, n_comp, init=i, n_init=r)
                          for _, i, r in choices]
                if all(m.n_components == 1 for m in models):
                    single.append(skill)
                    continue
                train = [m.log_likelihood(Z).mean() for m in models]
                held = [_held_out(Z, layout, n_comp, i, r) for _, i, r in choices]
                k = "given" if n_comp else "BIC"
                print(f"{cell_name:15s} {skill:10s} {len(Z):4d} {k:>5}   training:"
                      + "".join(f"{v:11.2f}" for v in train) + "   held out:"
                      + "".join(f"{v:11.2f}" for v in held) + "   "
                      + "/".join(str(m.n_components) for m in models))
    print(f"  (the BIC picks one component with every init, which then does not matter, for "
          f"{len(single)} more skills)")
    for kind, rows in summary.items():
        rows = np.array(rows)
        failed = np.isnan(rows[:, 0]).sum()
        print(f"\n(a3) {kind} states of all {len(rows)} skills at K = max(2, N // "
              f"{DEMOS_PER_COMPONENT}), training log-likelihood per state; the old init found "
              f"fewer than K clusters for {failed}:")
        _gain_summary(rows[np.isfinite(rows).all(axis=1)], choices)


def _forced(Z: np.ndarray, layout, choices: list[tuple[str, str, int]]) -> list[float]:
    """Training log-likelihood per state of each init at K = max(2, N // DEMOS_PER_COMPONENT)
    (NaN where the init finds fewer clusters)."""
    k = max(2, len(Z) // DEMOS_PER_COMPONENT)
    out = []
    for _, init, r in choices:
        try:
            fit = fit_tpgmm(Z, k, layout, init=init, n_init=r)
            out.append(fit.trace.log_likelihood[-1] / len(Z))
        except ValueError:   # fewer distinct states than components
            out.append(np.nan)
    return out


TRAJECTORY_SKILLS = {"scrabble-task1": ("Pi_St", "Tr_Fl"), "scrabble-task2": ("Pi_Bx", "Re_Fl2St"),
                     "scrabble-task3": ("Tr_Fl_J", "Ro_St_C"), "assembly": ("In_Pg", "At_St")}


def _switch(gap: np.ndarray) -> int:
    """The first step where the commanded gap changes by more than 1 cm from its start."""
    moved = np.flatnonzero(np.abs(gap - gap[0]) > 0.01)
    return int(moved[0]) if moved.size else len(gap) - 1


def _sequence_log_likelihood(model: TrajectoryModel, demo) -> float:
    """Log-likelihood per step (nats) of a demonstration under the model in its frames (the
    world GMM the retrieval uses, and the chain's durations), its likeliest end-effector turn."""
    gmm = model.model.in_frames(model.frames_at(demo.frames))
    best = -np.inf
    for k in range(model.ee_symmetry):
        x = observed(demo, k, model.ee_symmetry)
        try:
            ll = model.model.chain.posteriors(gmm.component_log_pdf(x)).log_likelihood
        except ValueError:   # no sequence of stays of the chain's durations fits
            ll = -np.inf
        best = max(best, ll / len(x))
    return best


def _held_out_errors(demos, learn, n_held: int) -> np.ndarray:
    """``(n, 4)`` per held-out demonstration (the first ``n_held``): gripper switch dz, dxy, end
    error (mm) and log-likelihood per step (nats), each learned from the other demonstrations."""
    rows = []
    for h, held in enumerate(demos[:n_held]):
        model = learn([d for i, d in enumerate(demos) if i != h])
        x = observed(held)
        reference = model.retrieve(x[0], held.frames)
        i, j = _switch(x[:, 7]), _switch(reference[:, 7])
        rows.append([1e3 * (reference[j, 2] - x[i, 2]),
                     1e3 * np.linalg.norm(reference[j, :2] - x[i, :2]),
                     1e3 * np.linalg.norm(reference[-1, :3] - x[-1, :3]),
                     _sequence_log_likelihood(model, held)])
    return np.array(rows)


def trajectory_table(cells: list[str], skills: list[str] | None, n_held: int) -> None:
    print(f"\n(b) trajectory TP-HSMM, leave-one-out over (up to {n_held}) demonstrations: "
          "equal stretches of time (K = 8, the default) against HSMM EM with durations (K = 8, "
          "and K chosen by the BIC among "
          f"{', '.join(map(str, COMPONENT_CHOICES))} on all demonstrations)")
    print("    gripper switch |dz| and dxy, end error: median / worst over held-out "
          "demonstrations (mm); held-out log-likelihood per step (nats, median)")
    print(f"{'cell':15s} {'skill':9s} {'method':11s} {'|dz|':>11s} {'dxy':>11s} {'end':>11s} "
          f"{'ll/step':>8s} {'fit s':>6s}")
    summary: dict[str, list] = {}
    for cell_name in cells:
        cell = load_cell(ROOT / "cells" / f"{cell_name}.yaml")
        sym = cell.robot.ee_symmetry
        demos = read_demonstrations(ROOT / "cells" / "demos" / f"{cell_name}.mcap")
        for skill in skills or TRAJECTORY_SKILLS.get(cell_name, ()):
            mine = [d for d in demos if d.skill == skill]
            if not mine:
                continue
            chosen = learn_trajectory(mine, n_components=None, segmentation="hsmm",
                                      ee_symmetry=sym).model.chain.n_components
            methods = {"time 8": dict(segmentation="time"), "hsmm 8": dict(segmentation="hsmm"),
                       f"hsmm {chosen} BIC": dict(segmentation="hsmm", n_components=chosen)}
            for name, options in methods.items():
                t0 = time.perf_counter()
                err = _held_out_errors(mine, lambda ds, o=options, s=sym: learn_trajectory(
                    ds, ee_symmetry=s, **o), n_held)
                seconds = (time.perf_counter() - t0) / len(err)
                key = name.split()[0] + (" BIC" if "BIC" in name else " 8")
                summary.setdefault(key, []).append(err)
                dz, dxy, end = np.abs(err[:, 0]), err[:, 1], err[:, 2]
                print(f"{cell_name:15s} {skill:9s} {name:11s} "
                      + " ".join(f"{np.median(v):5.1f}/{v.max():5.1f}" for v in (dz, dxy, end))
                      + f" {np.median(err[:, 3]):8.2f} {seconds:6.2f}")
    for key, errs in summary.items():
        err = np.concatenate(errs)
        print(f"  all skills, {key:8s}: |dz| median {np.median(np.abs(err[:, 0])):.1f} mm, end "
              f"median {np.median(err[:, 2]):.1f}, worst {err[:, 2].max():.1f} mm; "
              f"log-likelihood per step median {np.median(err[:, 3]):.2f} nats")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("init", "trajectory", "both"), default="both")
    ap.add_argument("--cells", nargs="*", default=list(CELLS))
    ap.add_argument("--skills", nargs="*", help="only these skills (default: all for (a), "
                    "two per cell for (b))")
    ap.add_argument("--synthetic", type=int, default=16, help="synthetic problems for (a)")
    ap.add_argument("--restarts", type=int, default=5)
    ap.add_argument("--held-out", type=int, default=12,
                    help="at most this many held-out demonstrations per skill for (b)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.part in ("init", "both"):
        synthetic_init_table(args.synthetic, args.restarts)
        skill_init_table(args.cells, args.skills, args.restarts)
    if args.part in ("trajectory", "both"):
        trajectory_table(args.cells, args.skills, args.held_out)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
