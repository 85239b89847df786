"""The ``skillcell`` command line.

``skillcell models-demo`` learns a skill model from seeded synthetic demonstrations, saves it,
loads it back and reproduces the skill in unseen situations; ``skillcell inspect`` checks a
model archive and summarises it; ``skillcell demos show`` checks a demonstration recording and
summarises it per skill; ``skillcell cell check`` validates a cell config and summarises it.
Errors a user can cause are printed as one line naming the
file and field, with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from skillcell import __version__
from skillcell.errors import SkillcellError


def _models_demo(args: argparse.Namespace) -> int:
    from skillcell.models.hsmm import TPHSMM, fit_tphsmm
    from skillcell.models.lqt import lqt_recursive, stepwise_targets
    from skillcell.models.storage import load_model, save_model
    from skillcell.models.synthetic import LAYOUT, demonstrate, demonstrations, random_frame_poses

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"skillcell {__version__}: learning a 3-frame skill from {args.demos} synthetic "
          f"demonstrations of {args.steps} steps (seed {args.seed})")
    demos = demonstrations(args.demos, args.steps, args.seed)
    t0 = time.perf_counter()
    fit = fit_tphsmm([d.local() for d in demos], args.components, LAYOUT, seed=args.seed)
    t_fit = time.perf_counter() - t0
    trace = fit.tpgmm_fit.trace
    print(f"  TP-HSMM fit: {t_fit * 1e3:.1f} ms, {trace.n_iter} EM iterations, "
          f"log-likelihood {trace.log_likelihood[-1]:.1f} nats")
    path = save_model(out / "skill.tphsmm.zip", fit.model, meta={
        "seed": args.seed, "demonstrations": args.demos, "steps": args.steps,
        "source": "skillcell.models.synthetic"})
    model = load_model(path, kind="tphsmm")
    assert isinstance(model, TPHSMM)
    print(f"  saved and reloaded {path}")

    rng = np.random.default_rng(args.seed + 1)
    rows = []
    print(f"  {'situation':>9} {'stays':>6} {'steps':>6} {'end error':>10} {'retrieval':>10}")
    for i in range(args.situations):
        truth = demonstrate(random_frame_poses(rng), args.steps, rng)
        t0 = time.perf_counter()
        gmm, segments = model.future_segments(truth.x[0], truth.frames)
        means, covs = stepwise_targets(gmm, segments)
        traj = lqt_recursive(truth.x[0], means, covs, LAYOUT, dt=args.dt)
        t_ret = time.perf_counter() - t0
        err = float(np.linalg.norm(traj.x[-1, :3] - truth.x[-1, :3]))
        rows.append({"situation": i, "stays": [[s.component, s.duration] for s in segments],
                     "end_error_m": err, "retrieval_s": t_ret,
                     "frame_poses": truth.frame_poses.tolist(), "trajectory": traj.x.tolist()})
        print(f"  {i:>9} {len(segments):>6} {len(traj.x):>6} {err * 1e3:>8.1f}mm "
              f"{t_ret * 1e3:>8.1f}ms")
    errors = [r["end_error_m"] for r in rows]
    report = out / "models-demo.json"
    report.write_text(json.dumps({
        "skillcell_version": __version__, "seed": args.seed, "demonstrations": args.demos,
        "steps": args.steps, "components": args.components, "fit_s": t_fit,
        "em_iterations": trace.n_iter, "model": str(path), "situations": rows}, indent=1))
    print(f"  median end error {np.median(errors) * 1e3:.1f} mm over {len(rows)} unseen "
          f"situations; report: {report}")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from skillcell.models.storage import load_model, read_manifest

    manifest = read_manifest(args.path)
    model = load_model(args.path)
    print(f"{args.path}: {manifest['kind']} model, format version {manifest['format_version']}, "
          f"written by skillcell {manifest['skillcell_version']}")
    print(f"  layout: dimension {manifest['layout']['dim']}, pose blocks at "
          f"{manifest['layout']['pose_starts']}")
    for name, spec in manifest["arrays"].items():
        print(f"  {name:<16} {spec['dtype']:<8} {tuple(spec['shape'])}")
    chain = getattr(model, "chain", None)
    if chain is not None:
        print("  durations [steps]: " + ", ".join(
            f"{m:.1f}+-{s:.1f}" for m, s in zip(chain.duration_mean, chain.duration_std, strict=False)))
    if manifest["meta"]:
        print(f"  meta: {json.dumps(manifest['meta'])}")
    return 0


def _demos_show(args: argparse.Namespace) -> int:
    from skillcell.demonstrations import summarize

    s = summarize(args.path)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    seed = "seed not recorded" if s["seed"] is None else f"seed {s['seed']}"
    print(f"{s['file']}: cell {s['cell']}, {seed}, {s['demonstrations']} demonstrations "
          f"(format version {s['format_version']}, written by skillcell {s['skillcell_version']})")
    for skill, k in s["skills"].items():
        d = k["duration_s"]
        print(f"  {skill}: {k['demonstrations']} demonstrations, duration {d['min']:.2f}/"
              f"{d['median']:.2f}/{d['max']:.2f} s (min/median/max), {k['samples']} samples")
        print(f"    objects: {', '.join(k['objects']) or 'none'}; free: {', '.join(k['free']) or 'none'}")
    discarded = "; ".join(
        f"{skill} {sum(counts.values())} (" + ", ".join(f"{r} {n}" for r, n in counts.items()) + ")"
        for skill, counts in s["discarded"].items())
    print(f"  discarded: {discarded or 'none'}")
    return 0


def _cell_check(args: argparse.Namespace) -> int:
    from skillcell.config import load_cell
    from skillcell.placement import home_placements

    cell = load_cell(args.path)
    homes = home_placements(cell)
    print(f"{cell.path}: cell {cell.name} is valid. {cell.description}")
    bus = f"bus {cell.bus.mode}" + (f" via {', '.join(cell.bus.connect)}" if cell.bus.connect else "")
    print(f"  robot {cell.robot.model.name}, driver {cell.driver.plugin} at "
          f"{cell.driver.control_rate_hz:g} Hz, {bus}")
    for f in cell.fixtures.values():
        print(f"  fixture {f.name}: {len(f.parts)} parts, top at z = {f.top():.3f} m")
    for o in cell.objects.values():
        print(f"  object {o.name}: {len(o.parts)} parts, {o.mass:g} kg; stances {', '.join(o.stances)}; "
              f"grasps {', '.join(o.grasps)}; home {o.home.stance} at "
              f"{np.round(homes[o.name][:3], 3).tolist()}")
    print(f"  regions: {', '.join(f'{r.name} (on {r.surface})' for r in cell.regions.values())}")
    for k in cell.skills.values():
        free = ", ".join(f"{p.name} ({p.kind})" for p in k.free) or "none"
        demo = f"{len(k.demo['steps'])} demo steps" if k.demo else "no demo script"
        print(f"  skill {k.name}: objects {', '.join(k.objects) or 'none'}; free {free}; {demo}")
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="skillcell", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=f"skillcell {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("models-demo", help="learn a TP-HSMM skill and reproduce it in new situations")
    demo.add_argument("--out", type=Path, default=Path("runs/models-demo"),
                      help="folder for the model archive and the JSON report")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--demos", type=_positive_int, default=10, help="number of demonstrations")
    demo.add_argument("--steps", type=_positive_int, default=60, help="time steps per demonstration")
    demo.add_argument("--components", type=_positive_int, default=8, help="TP-HSMM components")
    demo.add_argument("--situations", type=_positive_int, default=5, help="unseen situations to reproduce")
    demo.add_argument("--dt", type=_positive_float, default=0.1, help="time step [s]")
    demo.set_defaults(run=_models_demo)

    insp = sub.add_parser("inspect", help="check a model archive and summarise it")
    insp.add_argument("path", type=Path)
    insp.set_defaults(run=_inspect)

    cell = sub.add_parser("cell", help="cell configs")
    cell_sub = cell.add_subparsers(dest="action", required=True)
    check = cell_sub.add_parser("check", help="validate a cell config and summarise it")
    check.add_argument("path", type=Path, metavar="CELL", help="the cell config (YAML)")
    check.set_defaults(run=_cell_check)

    demos = sub.add_parser("demos", help="demonstration recordings")
    demos_sub = demos.add_subparsers(dest="action", required=True)
    show = demos_sub.add_parser("show", help="check a demonstration recording and summarise it per skill")
    show.add_argument("path", type=Path, metavar="FILE", help="the recording (MCAP)")
    show.add_argument("--json", action="store_true", help="print the summary as JSON")
    show.set_defaults(run=_demos_show)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except SkillcellError as e:
        print(f"skillcell: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:   # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
