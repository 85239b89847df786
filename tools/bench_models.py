"""Benchmark of the model library on a skill-sized problem.

10 demonstrations x 60 steps, 3 frames, 8 components, 8 dimensions (pose and gripper), from the
seeded synthetic skill of ``skillcell.models.synthetic``. Prints one table (median and p90 of
repeated runs) and optionally writes it as JSON with the seed and library versions.

    python tools/bench_models.py [--repeats 20] [--json runs/bench_models.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy

import skillcell
from skillcell.models.frames import Frame
from skillcell.models.hsmm import fit_tphsmm
from skillcell.models.lqt import lqt_batch, lqt_recursive, stepwise_targets
from skillcell.models.synthetic import LAYOUT, demonstrate, demonstrations, random_frame_poses
from skillcell.models.tpgmm import fit_tpgmm


def timeit(fn, repeats: int, inner: int = 1) -> np.ndarray:
    """Seconds per call of ``fn`` over ``repeats`` timings of ``inner`` calls each."""
    fn()  # warm caches and imports
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)

    n_demos, n_steps, k, dt = 10, 60, 8, 0.1
    demos = demonstrations(n_demos, n_steps, args.seed)
    Z = [d.local() for d in demos]
    Zcat = np.concatenate(Z)
    lengths = [n_steps] * n_demos
    rng = np.random.default_rng(args.seed + 1)
    new = demonstrate(random_frame_poses(rng), n_steps, rng)  # an unseen situation
    frames = new.frames
    x_now = new.x[0]

    tp_fit = fit_tpgmm(Zcat, k, LAYOUT, lengths=lengths)
    hsmm = fit_tphsmm(Z, k, LAYOUT).model
    gmm = hsmm.in_frames(frames)
    _, segments = hsmm.future_segments(x_now, frames, horizon=n_steps)
    mu, cov = stepwise_targets(gmm, segments)
    x0 = x_now[None]

    rows = {
        "tpgmm_fit": timeit(lambda: fit_tpgmm(Zcat, k, LAYOUT, lengths=lengths), args.repeats),
        "tphsmm_fit": timeit(lambda: fit_tphsmm(Z, k, LAYOUT), args.repeats),
        "frames_from_3_poses": timeit(
            lambda: [Frame.from_pose(p, LAYOUT) for p in new.frame_poses], args.repeats, 200),
        "transform_and_multiply": timeit(lambda: hsmm.in_frames(frames), args.repeats, 200),
        "log_pdf_one_state": timeit(lambda: gmm.log_pdf(x0), args.repeats, 200),
        "transform_and_evaluate": timeit(
            lambda: hsmm.tpgmm.in_frames(frames).log_pdf(x0), args.repeats, 200),
        "future_segments_60": timeit(
            lambda: hsmm.future_segments(x_now, frames, horizon=n_steps), args.repeats, 5),
        "lqt_batch_60": timeit(
            lambda: lqt_batch(x_now, mu, cov, LAYOUT, dt=dt), args.repeats, 3),
        "lqt_recursive_60": timeit(
            lambda: lqt_recursive(x_now, mu, cov, LAYOUT, dt=dt), args.repeats, 3),
    }
    retrieved = lqt_recursive(x_now, mu, cov, LAYOUT, dt=dt)
    end_error = float(np.linalg.norm(retrieved.x[-1, :3] - new.x[-1, :3]))

    print(f"skillcell {skillcell.__version__} models benchmark: {n_demos} demos x {n_steps} steps, "
          f"{len(frames)} frames, {k} components, {LAYOUT.dim} dims, seed {args.seed}")
    print(f"EM iterations: {tp_fit.trace.n_iter} (converged: {tp_fit.trace.converged})")
    print(f"{'operation':<26}{'median':>12}{'p90':>12}")
    figures = {}
    for name, t in rows.items():
        med, p90 = np.median(t), np.percentile(t, 90)
        figures[name] = {"median_s": med, "p90_s": p90, "repeats": len(t)}
        unit, scale = ("ms", 1e3) if med > 1e-3 else ("us", 1e6)
        print(f"{name:<26}{med * scale:>10.1f}{unit}{p90 * scale:>10.1f}{unit}")
    print(f"retrieved end point vs an unseen demonstration: {end_error * 1000:.1f} mm")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "benchmark": "models", "seed": args.seed, "figures": figures,
            "em_iterations": tp_fit.trace.n_iter, "end_error_m": end_error,
            "versions": {"skillcell": skillcell.__version__, "numpy": np.__version__,
                         "scipy": scipy.__version__, "python": sys.version.split()[0],
                         "machine": platform.machine()},
        }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
