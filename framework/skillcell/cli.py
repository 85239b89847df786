"""The ``skillcell`` command line.

``skillcell models-demo`` learns a skill model from seeded synthetic demonstrations, saves it,
loads it back and reproduces the skill in unseen situations; ``skillcell inspect`` checks a
model archive and summarises it; ``skillcell demos show`` checks a demonstration recording and
summarises it per skill; ``skillcell cell check`` validates a cell config and summarises it;
``skillcell skill learn|show|run`` learns skill bundles from recordings, summarises one, and runs
a learned skill on the emulated arm; ``skillcell log repair`` rewrites a cut MCAP file whole;
``skillcell certs`` makes a secured cell's certificates.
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
    if s["cell"] is None:   # a cut file: the metadata record, written last, is lost
        print(f"{s['file']}: cell, seed, format version unknown (the metadata is cut off), "
              f"{s['demonstrations']} complete demonstrations")
    else:
        print(f"{s['file']}: cell {s['cell']}, {seed}, {s['demonstrations']} demonstrations "
              f"(format version {s['format_version']}, written by skillcell "
              f"{s['skillcell_version']})")
    if s["recovered"] is not None:
        print(f"  {s['recovered']['line']}; `skillcell log repair {s['file']}` rewrites it whole")
    if s["repaired"] is not None:
        print(f"  repaired from {s['repaired']}")
    for skill, k in s["skills"].items():
        d = k["duration_s"]
        print(f"  {skill}: {k['demonstrations']} demonstrations, duration {d['min']:.2f}/"
              f"{d['median']:.2f}/{d['max']:.2f} s (min/median/max), {k['samples']} samples")
        print(f"    objects: {', '.join(k['objects']) or 'none'}; free: {', '.join(k['free']) or 'none'}")
    discarded = "unknown" if s["discarded"] is None else "; ".join(
        f"{skill} {sum(counts.values())} (" + ", ".join(f"{r} {n}" for r, n in counts.items()) + ")"
        for skill, counts in s["discarded"].items()) or "none"
    print(f"  discarded: {discarded}")
    return 0


def _cell_list(args: argparse.Namespace) -> int:
    from skillcell.config import load_cell
    from skillcell.shipped import SHORT_NAMES, shipped_cells
    short = {v: k for k, v in SHORT_NAMES.items()}
    for path in shipped_cells():
        cell = load_cell(path)
        name = f"{cell.name} ({short[cell.name]})" if cell.name in short else cell.name
        print(f"{name:26} {len(cell.skills):2} skills  {cell.description}")
    return 0


def _cell_new(args: argparse.Namespace) -> int:
    from skillcell.config import build_cell
    from skillcell.parsing import parse_yaml
    from skillcell.shipped import cell_path, new_cell
    out = args.out or Path(f"{args.name}.yaml")
    if out.exists():
        raise SkillcellError("will not overwrite an existing file", path=out)
    text = new_cell(args.name, cell_path(args.source) if args.source else None)
    build_cell(parse_yaml(text, out), out)   # the name and the rest, as cell check checks it
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"{out}: new cell {args.name}; check it with `skillcell cell check {out}`")
    return 0


def _cell_check(args: argparse.Namespace) -> int:
    from skillcell.placement import home_placements

    cell = _load(args.path)
    homes = home_placements(cell)
    print(f"{cell.path}: cell {cell.name} is valid. {cell.description}")
    bus = f"bus {cell.bus.mode}" + (f" via {', '.join(cell.bus.connect)}" if cell.bus.connect else "")
    if cell.bus.tls:
        bus += f", secured (mutual TLS, access control; certificates in {cell.bus.tls.certs})"
    if cell.bus.operators:
        bus += f", operators {', '.join(cell.bus.operators)}"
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


def _skill_learn(args: argparse.Namespace) -> int:
    from skillcell.skills.library import learn_recordings

    t0 = time.perf_counter()

    def progress(bundle, path):
        ms = 1e3 * sum(bundle.provenance["learning_s"].values())
        print(f"  {bundle.name}: {bundle.provenance['demonstrations']} demonstrations, learned in "
              f"{ms:.1f} ms -> {path}", flush=True)

    symmetry, components = args.ee_symmetry, None
    if args.cell is not None:
        from skillcell.demonstrations import read_meta

        cell = _load(str(args.cell))
        symmetry, components = symmetry or cell.robot.ee_symmetry, cell.precondition_components()
        for r in args.recordings:
            recorded = read_meta(r)["cell"]
            if recorded != cell.name:
                raise SkillcellError(f"recorded in cell {recorded!r}, not {cell.name!r} of {args.cell}",
                                     path=r)
    written = learn_recordings(args.recordings, args.out, skills=args.skills, ee_symmetry=symmetry or 1,
                               seed=args.seed, precondition_components=components, progress=progress)
    print(f"{len(written)} skill bundles in {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _skill_show(args: argparse.Namespace) -> int:
    from skillcell.plugins import load_skill

    b = load_skill(args.name, cell=args.cell)
    chain = b.trajectory.model.chain
    if args.json:
        print(json.dumps({"skill": b.name, "objects": list(b.objects), "frames": list(b.frames),
                          "free": [f.to_dict() for f in b.free], "ee_symmetry": b.ee_symmetry,
                          "components": chain.n_components,
                          "durations_s": (chain.duration_mean * b.trajectory.dt).tolist(),
                          "provenance": b.provenance}, indent=1))
        return 0
    p = b.provenance
    recordings = ", ".join(f"{r['file']} ({r['sha256'][:12]})" for r in p["recordings"]) or "not recorded"
    print(f"skill {b.name}: objects {', '.join(b.objects) or 'none'}; frames {', '.join(b.frames)}; "
          f"end effector symmetry {b.ee_symmetry}")
    print(f"  learned from {p['demonstrations']} demonstrations of {recordings}, seed {p['seed']}, "
          f"skillcell {p['skillcell_version']}, in "
          + ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in p["learning_s"].items()))
    print(f"  trajectory: TP-HSMM, {chain.n_components} components, dt {b.trajectory.dt:g} s, "
          f"in frames {', '.join(b.trajectory.frames)}")
    for k in range(chain.n_components):
        mean, std = chain.duration_mean[k] * b.trajectory.dt, chain.duration_std[k] * b.trajectory.dt
        nxt = np.exp(chain.log_transition[k])
        to = ", ".join(f"{j} {nxt[j]:.2f}" for j in np.flatnonzero(nxt > 0.01)) or "-"
        start, end = np.exp(chain.log_initial[k]), np.exp(chain.log_exit[k])
        print(f"    component {k}: stays {mean:.2f} +- {std:.2f} s; start {start:.2f}, end {end:.2f}, "
              f"next: {to}")
    for kind, m in (("precondition", b.precondition), ("effect", b.effect)):
        print(f"  {kind}: TP-GMM, {m.model.n_components} components over {m.model.dim} dimensions "
              f"in frames {', '.join(m.frames)}")
    for f in b.free:
        pos = ", ".join(f"{a} [{lo:.3f}, {hi:.3f}]" for a, (lo, hi) in zip("xyz", f.position, strict=True))
        print(f"  free {f.name}: {pos} m; yaw [{f.yaw[0]:.2f}, {f.yaw[1]:.2f}] rad (as demonstrated)")
    if not b.free:
        print("  free parameters: none")
    return 0


def _skill_run(args: argparse.Namespace) -> int:
    from skillcell.config import load_cell
    from skillcell.execution.motion import MotionPath
    from skillcell.execution.trial import describe, try_skill
    from skillcell.plugins import load_driver, load_skill
    from skillcell.skills.parameters import parse_free_values

    cell = load_cell(args.cell)
    skill = cell.skill(args.name)
    params = parse_free_values(args.param, "--param")
    unknown = sorted(set(params) - {p.name for p in skill.free})
    if unknown:
        known = ", ".join(p.name for p in skill.free) or "none"
        raise SkillcellError(f"skill {skill.name} has no free parameter {', '.join(unknown)} "
                             f"(it has: {known})")
    bundles = {}

    def load(name):
        if name not in bundles:
            bundles[name] = load_skill(args.bundles / name if args.bundles else name, cell=cell.name)
        return bundles[name]

    driver = load_driver(cell, gui=True) if args.gui else load_driver(cell)
    try:
        t0 = time.perf_counter()
        motion = MotionPath.for_cell(cell, driver)
        outcomes = try_skill(cell, skill.name, motion, load, free=params, seed=args.seed)
        wall = time.perf_counter() - t0
    finally:
        driver.close()
    for o in outcomes:
        free = ", ".join(f"{k} {np.round(v, 3).tolist()}" for k, v in o.free.items()) or "no free parameters"
        print(f"{o.skill}: {free}; precondition confidence {o.confidence:.3f}")
        if o.unreachable:
            print(f"  not run: {o.unreachable}")
        for line in describe(cell, o.observed, cell.skill(o.skill).objects):
            print(f"  {line}")
        for obj, (cm, deg) in o.effect_errors(cell.skill(o.skill).objects).items():
            print(f"  effect model predicted {obj} within {cm:.2f} cm and {deg:.1f} deg")
        print(f"  gripper {'holds' if o.observed.grasped else 'holds nothing'}, "
              f"end effector at {np.round(o.observed.ee[:3], 3).tolist()} m")
    print(f"{len(outcomes)} learned skills run in {wall:.1f} s (seed {args.seed})")
    return 1 if any(o.unreachable for o in outcomes) else 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _cpus(text: str) -> list[int]:
    try:
        return [int(c) for c in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPU numbers separated by commas, got {text!r}") from None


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
    check.add_argument("path", metavar="CELL", help="the cell config (YAML), or a shipped cell's name")
    check.set_defaults(run=_cell_check)
    new = cell_sub.add_parser("new", help="a new cell config from the template or an existing "
                              "cell, checked as cell check does")
    new.add_argument("name", metavar="NAME", help="the new cell's name (a letter, then letters, "
                     "digits, _ or -)")
    new.add_argument("--from", dest="source", metavar="CELL",
                     help="copy this cell config (a path or a shipped cell's name) instead")
    new.add_argument("--out", type=Path, help="where to write it (default ./NAME.yaml)")
    new.set_defaults(run=_cell_new)
    listing = cell_sub.add_parser("list", help="the shipped cells, by name")
    listing.set_defaults(run=_cell_list)

    demos = sub.add_parser("demos", help="demonstration recordings")
    demos_sub = demos.add_subparsers(dest="action", required=True)
    show = demos_sub.add_parser("show", help="check a demonstration recording and summarise it per skill")
    show.add_argument("path", type=Path, metavar="FILE", help="the recording (MCAP)")
    show.add_argument("--json", action="store_true", help="print the summary as JSON")
    show.set_defaults(run=_demos_show)
    rec = demos_sub.add_parser("record", help="record demonstrations of a skill from the bus "
                               "while an operator teleoperates, between start/stop/discard marks")
    rec.add_argument("cell", metavar="CELL", help="the cell config, or a shipped cell's name")
    rec.add_argument("--skill", required=True, help="the skill demonstrated")
    rec.add_argument("--out", type=Path, required=True, help="the recording to write (MCAP)")
    rec.add_argument("--count", type=_positive_int, help="end after this many demonstrations")
    rec.add_argument("--seed", type=int, default=0,
                     help="draws the free parameters a start mark does not give")
    rec.set_defaults(run=_demos_record)

    skill = sub.add_parser("skill", help="learned skills (bundles)")
    skill_sub = skill.add_subparsers(dest="action", required=True)
    learn = skill_sub.add_parser("learn", help="learn a bundle for every skill in recordings of one cell")
    learn.add_argument("recordings", nargs="+", type=Path, metavar="RECORDING", help="MCAP recordings")
    learn.add_argument("--out", type=Path, required=True, help="directory for the bundles (DIR/<skill>/)")
    learn.add_argument("--skills", nargs="+", help="only these skills")
    learn.add_argument("--cell", metavar="CELL",
                       help="the cell config the recordings were made in, or a shipped cell's "
                            "name (gives --ee-symmetry)")
    learn.add_argument("--ee-symmetry", type=_positive_int,
                       help="the end effector grasps the same turned by 2 pi / N about its approach axis "
                            "(2 for a parallel gripper); default: the cell's, else 1")
    learn.add_argument("--seed", type=int, default=0)
    learn.set_defaults(run=_skill_learn)
    sshow = skill_sub.add_parser("show", help="summarise a bundle: components, frames, durations, "
                                 "free parameters")
    sshow.add_argument("name", metavar="NAME",
                       help="a bundle directory or an installed skill (<cell>.<skill>)")
    sshow.add_argument("--cell", help="the cell name, to give just the skill")
    sshow.add_argument("--json", action="store_true")
    sshow.set_defaults(run=_skill_show)
    srun = skill_sub.add_parser("run", help="run a learned skill on the emulated arm from a random start")
    srun.add_argument("name", metavar="NAME", help="the skill")
    srun.add_argument("--cell", type=Path, required=True, metavar="CELL", help="the cell config (YAML)")
    srun.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                      help="a free parameter: yaw=RAD, or target=X,Y (region coordinates) or X,Y,Z "
                           "(world, m)")
    srun.add_argument("--bundles", type=Path,
                      help="a directory of bundles (DIR/<skill>/) instead of the installed plugins")
    srun.add_argument("--seed", type=int, default=0, help="the random start")
    srun.add_argument("--gui", action="store_true", help="show the PyBullet window")
    srun.set_defaults(run=_skill_run)

    bench = sub.add_parser("bench", help="a task end to end: training plans by hybrid search, the GTN, "
                                         "validation problems solved online on the emulated arm")
    bench.add_argument("task", help="task1, task2, task3, assembly, or a cell config file; all: "
                                    "the four in turn, one report, table and figures; report DIR "
                                    "[REPORT ...]: the table and figures again from report files")
    bench.add_argument("paths", nargs="*", type=Path, metavar="DIR [REPORT ...]",
                       help="for report: the directory, and the report files to combine (default "
                            "DIR/report.json)")
    bench.add_argument("--train", type=int,
                       help="training problems (default the paper's: task1 100, task2 150, task3 500, "
                            "assembly 80; 100 for another cell)")
    bench.add_argument("--validation", type=int, default=100, help="validation problems (default 100)")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--jobs", type=_positive_int,
                       help="workers (default 2 processes; with Ray, the cluster's CPUs)")
    bench.add_argument("--executor", choices=["processes", "ray"], default="processes",
                       help="where the training plans, validation episodes and baselines run: "
                            "local processes (default) or Ray (the ray extra)")
    bench.add_argument("--ray-address", metavar="HOST:PORT",
                       help="with --executor ray, the head node of an existing cluster (or "
                            "auto); default a local Ray instance, started and stopped here")
    bench.add_argument("--resume", action="store_true",
                       help="go on with an interrupted run in the same --out from its shards "
                            "(DIR/*.shards/), keeping the problems finished; refused if they "
                            "were made with other options")
    bench.add_argument("--expansions", type=int, default=2000, metavar="N",
                       help="the hybrid search's budget per training problem: states expanded "
                            "(default 2000; the same dataset on any machine)")
    bench.add_argument("--time-limit", type=float, metavar="S",
                       help="also stop each training search after S s (default no time limit: "
                            "a time limit makes the dataset depend on the machine's load)")
    bench.add_argument("--out", type=Path,
                       help="directory for the dataset, GTN and episodes (default runs/<cell>; "
                            "for all runs/bench-all, each task in a folder named by its cell)")
    bench.add_argument("--skills", choices=["recording", "plugins"], default="recording",
                       help="learn the skill bundles from the cell's recording first (default), or use "
                            "the installed skill plugins")
    bench.add_argument("--recording", type=Path,
                       help="recording to learn from (default cells/demos/<cell>.mcap beside the config)")
    bench.add_argument("--planners", metavar="NAMES",
                       help="the planners run on the same validation problems and printed side "
                            "by side, comma separated: gtn (always), hb-lfd (the hybrid search "
                            "online), hb-mp (the search over RRT-Connect skills in a simulated "
                            "copy), mlp, npi (learned policies); hb-mp, mlp and npi need the "
                            "baselines extra; default every one installed")
    bench.add_argument("--baselines", metavar="NAMES",
                       help="deprecated: the same as --planners gtn,NAMES")
    bench.add_argument("--hb-lfd-expansions", type=_positive_int, default=250, metavar="N",
                       help="Hb-lfd's budget: states expanded per problem, shared by its "
                            "searches (default 250; no time limit, so a run repeats)")
    bench.add_argument("--hb-mp-expansions", type=int, default=40, metavar="N",
                       help="Hb-mp's budget: states expanded per search (default 40)")
    bench.add_argument("--completion", type=float, metavar="S",
                       help="where the GTN stops short of a validation goal, the hybrid search "
                            "takes over for up to S s (reported beside the GTN's own success); "
                            "default off")
    bench.add_argument("--practice", type=_positive_int, metavar="N",
                       help="before the validation, solve N practice problems with the search "
                            "completing the GTN (for --completion s, default 60) and learn the "
                            "GTN again with the plans completed; the GTN before that is "
                            "validated too and reported beside it; default off")
    bench.add_argument("--perception-noise", metavar="MM,DEG",
                       help="the emulated cell observes the object poses in validation with this "
                            "noise: std per world axis of position (mm) and of the rotation "
                            "vector (degrees); over the cell config's driver/perception; "
                            "success is judged on the true state")
    bench.add_argument("--perception-latency", metavar="MS",
                       help="and this long (ms) after the fact")
    bench.add_argument("--json", type=Path, help="also write the report here")
    bench.add_argument("--quiet", action="store_true", help="no progress bars")
    bench.set_defaults(run=_bench)
    plug = sub.add_parser("plugins", help="the installed plugins of every entry point group, where each "
                          "comes from, and why any failed to load")
    plug.add_argument("--json", action="store_true", help="print the list as JSON")
    plug.set_defaults(run=_plugins)

    cell_help = "cell config (a path, or the name of a shipped cell: scrabble-task1, task1, ...)"
    run = sub.add_parser("run", help="operate a cell: its kernel and its driver (a child process) on "
                         "an embedded zenoh bus, until Ctrl-C")
    run.add_argument("cell", help=cell_help)
    _kernel_options(run)
    run.add_argument("--gui", action="store_true", help="show the emulated cell (PyBullet GUI)")
    run.add_argument("--pin", action="store_true",
                     help="the driver on the first CPU, the kernel on the others")
    run.add_argument("--web", type=int, metavar="PORT",
                     help="also serve the cell's web page on localhost:PORT (skillcell web)")
    run.set_defaults(run=_run)

    kern = sub.add_parser("kernel", help="the kernel alone: it finds the cell's driver over zenoh")
    kern.add_argument("cell", help=cell_help)
    _kernel_options(kern)
    kern.set_defaults(run=_kernel)

    drv = sub.add_parser("driver", help="the cell's driver alone, in real time on the bus")
    drv.add_argument("cell", help=cell_help)
    drv.add_argument("--problem", type=int, metavar="K",
                     help="start the emulated cell in validation problem K's initial state")
    drv.add_argument("--gui", action="store_true", help="show the emulated cell (PyBullet GUI)")
    drv.add_argument("--name", default="driver", help="its name on the bus (default driver)")
    drv.add_argument("--cpus", type=_cpus, metavar="LIST", help="run on these CPUs only, e.g. 0")
    drv.add_argument("--parent", type=int, metavar="PID",
                     help="end when process PID (the kernel that started it) is gone")
    drv.set_defaults(run=_driver)

    rem = sub.add_parser("remote", help="the operator's client: goal, stop, pause, resume, status, plan, "
                         "watch, from any process that reaches the cell's bus")
    rem.add_argument("cell", help=cell_help)
    rem.add_argument("action", choices=["goal", "stop", "pause", "resume", "status", "plan", "watch"])
    rem.add_argument("--pose", action="append", metavar="OBJECT=x,y,z,qx,qy,qz,qw",
                     help="goal pose of an object (m; repeatable)")
    rem.add_argument("--problem", type=int, metavar="K", help="the goal of validation problem K")
    rem.add_argument("--no-wait", action="store_true", help="goal: return once sent")
    rem.add_argument("--timeout", type=_positive_float, default=300.0, help="goal: s to wait (default 300)")
    rem.add_argument("--reason", help="stop, pause, resume: why (logged)")
    rem.add_argument("--for", dest="duration", type=_positive_float, help="watch: s (default: until Ctrl-C)")
    rem.add_argument("--explain", action="store_true", help="watch: also every decision, explained")
    rem.add_argument("--json", action="store_true", help="print JSON")
    rem.add_argument("--operator", help="command as this operator (default: the cell's first; "
                     "in a secured cell, the certificate used)")
    rem.set_defaults(run=_remote)

    tele = sub.add_parser("teleop", help="drive the cell's arm from the keyboard over the bus "
                          "(cmd/teleop twists; the driver holds the arm when keys stop)")
    tele.add_argument("cell", help=cell_help)
    tele.add_argument("--operator", help="command as this operator (default: the cell's first)")
    tele.add_argument("--hub", action="store_true",
                      help="stand where the kernel listens: when neither a kernel nor "
                           "skillcell demos record runs")
    tele.set_defaults(run=_teleop)

    web = sub.add_parser("web", help="the operator's web page of a cell: its state in 3D, "
                         "decisions, GTN and controls, fed live from the bus")
    web.add_argument("cell", help=cell_help)
    web.add_argument("--port", type=int, default=8080,
                     help="HTTP port (default 8080; 0: any free one)")
    web.add_argument("--address", default="127.0.0.1",
                     help="address to serve on (default 127.0.0.1; 0.0.0.0: every interface)")
    web.add_argument("--gtn", type=Path,
                     help="the kernel's GTN file, to draw (default runs/<cell>/gtn.json)")
    web.add_argument("--operator", help="command as this operator (default: the cell's first; "
                     "in a secured cell, the certificate used)")
    web.add_argument("--parent", type=int, metavar="PID",
                     help="end when process PID (the kernel that started it) is gone")
    web.set_defaults(run=_web)

    fox = sub.add_parser("foxglove", help="the cell's frames and shapes live for Foxglove (its "
                         "WebSocket protocol), fed from the bus; needs skillcell[foxglove]")
    fox.add_argument("cell", help=cell_help)
    fox.add_argument("--port", type=int, default=8765,
                     help="WebSocket port (default 8765, Foxglove's; 0: any free one)")
    fox.add_argument("--address", default="127.0.0.1",
                     help="address to serve on (default 127.0.0.1; 0.0.0.0: every interface)")
    fox.add_argument("--operator", help="the bus identity to watch as (default: the cell's "
                     "first operator; in a secured cell, its certificate)")
    fox.set_defaults(run=_foxglove)

    certs = sub.add_parser("certs", help="a secured cell's certificates: a CA, and a certificate "
                           "and key per identity (kernel, driver, recorder, each operator)")
    certs.add_argument("cell", help=cell_help)
    certs.add_argument("--out", type=Path, help="where (default: the config's bus.tls.certs)")
    certs.add_argument("--host", action="append", metavar="HOST",
                       help="a name or address the peers are reached at (repeatable; default "
                       "localhost and 127.0.0.1)")
    certs.add_argument("--days", type=_positive_int, default=365, help="validity (default 365)")
    certs.set_defaults(run=_certs)

    rep = sub.add_parser("replay", help="an execution log (MCAP) printed, or published again on a cell's bus")
    rep.add_argument("log", type=Path, help="a log written by run/kernel --log")
    rep.add_argument("--cell", help="publish on this cell's bus (it stands in for the kernel's endpoint)")
    rep.add_argument("--speed", type=float, default=1.0, help="times real time; 0: as fast as possible")
    rep.add_argument("--keys", help="only keys containing this text (e.g. events)")
    rep.add_argument("--print", dest="printing", action="store_true", help="print key and payload per line")
    rep.add_argument("--wait", type=float, default=1.0, help="s for subscribers to connect first (default 1)")
    rep.set_defaults(run=_replay)

    log = sub.add_parser("log", help="MCAP files: execution logs and demonstration recordings")
    log_sub = log.add_subparsers(dest="action", required=True)
    fix = log_sub.add_parser("repair", help="rewrite a cut or damaged MCAP file whole: every "
                             "message recovered, with a summary and footer")
    fix.add_argument("path", type=Path, metavar="FILE", help="the MCAP file")
    fix.add_argument("--out", type=Path,
                     help="where to write (default: beside FILE, as <stem>.repaired.mcap)")
    fix.add_argument("--in-place", action="store_true", help="replace FILE itself")
    fix.set_defaults(run=_log_repair)
    scene = log_sub.add_parser("scene", help="a demonstration recording for Foxglove's 3D panel: "
                               "the arm's and objects' frames and shapes in its schemas")
    scene.add_argument("path", type=Path, metavar="RECORDING", help="a demonstration recording")
    scene.add_argument("--cell", help="its cell config (default the shipped cell it names)")
    scene.add_argument("--skill", help="only this skill's demonstrations")
    scene.add_argument("--out", type=Path,
                       help="where to write (default: beside RECORDING, as <stem>.scene.mcap)")
    scene.set_defaults(run=_log_scene)

    expl = sub.add_parser("explain", help="why the GTN chose what it did: the decisions of solved problems")
    expl.add_argument("episodes", type=Path, help="episodes.json written by skillcell bench")
    expl.add_argument("--problem", type=int, help="only this validation problem")
    expl.add_argument("--failed", action="store_true", help="only the problems that failed")
    expl.set_defaults(run=_explain)
    return ap


def _kernel_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gtn", type=Path,
                   help="the GTN file (default runs/<cell>/gtn.json, as skillcell bench writes)")
    p.add_argument("--log", type=Path, help="record everything on the cell's bus to this MCAP file")
    p.add_argument("--problem", type=int, metavar="K",
                   help="start in validation problem K and pursue its goal")
    p.add_argument("--once", action="store_true", help="exit when the first goal ends (status 0 if reached)")
    p.add_argument("--cpus", type=_cpus, metavar="LIST", help="run on these CPUs only, e.g. 1 or 2,3")
    p.add_argument("--completion", type=float, metavar="S",
                   help="where the GTN stops short of a goal, the hybrid search takes over for "
                        "up to S s of planning; default off")
    p.add_argument("--learn", action="store_true",
                   help="with --completion: learn each plan the search completes, rewriting "
                        "the GTN file (its training plans must be beside it, as bench writes "
                        "them; the completed ones go to <gtn>-online-plans.json)")


def _load(text: str):
    """A cell config from a path or a shipped cell's name."""
    from skillcell.config import load_cell
    from skillcell.shipped import cell_path
    return load_cell(cell_path(text))


def _run(args: argparse.Namespace) -> int:
    from skillcell import operate
    cell = _load(args.cell)
    split = operate.split_cpus() if args.pin else None
    kernel_cpus, driver_cpus = split if split else (args.cpus, None)
    return operate.run_kernel(cell, gtn=args.gtn, log=args.log, goal_problem=args.problem, once=args.once,
                              driver=operate.driver_command(cell, args.problem, args.gui, driver_cpus),
                              cpus=kernel_cpus, web=args.web, completion=args.completion,
                              learn=args.learn)


def _kernel(args: argparse.Namespace) -> int:
    from skillcell import operate
    return operate.run_kernel(_load(args.cell), gtn=args.gtn, log=args.log, goal_problem=args.problem,
                              once=args.once, cpus=args.cpus, completion=args.completion,
                              learn=args.learn)


def _driver(args: argparse.Namespace) -> int:
    from skillcell import operate
    return operate.run_driver(_load(args.cell), problem=args.problem, gui=args.gui or None, name=args.name,
                              cpus=args.cpus, parent=args.parent)


def _remote(args: argparse.Namespace) -> int:
    from skillcell import operate
    return operate.remote(_load(args.cell), args.action, poses=args.pose, problem=args.problem,
                          wait=not args.no_wait, timeout=args.timeout, reason=args.reason,
                          duration=args.duration, as_json=args.json, explain=args.explain,
                          operator=args.operator)


def _teleop(args: argparse.Namespace) -> int:
    from skillcell import operate
    return operate.teleop_keyboard(_load(args.cell), operator=args.operator, hub=args.hub)


def _demos_record(args: argparse.Namespace) -> int:
    from skillcell import operate
    cell = _load(args.cell)
    cell.skill(args.skill)   # a clear error before the bus
    return operate.record_demos(cell, args.skill, args.out, count=args.count, seed=args.seed)


def _web(args: argparse.Namespace) -> int:
    from skillcell.operate import default_gtn
    from skillcell.web.server import serve
    cell = _load(args.cell)
    return serve(cell, args.gtn or default_gtn(cell), address=args.address, port=args.port,
                 operator=args.operator, parent=args.parent)


def _foxglove(args: argparse.Namespace) -> int:
    from skillcell.bus.foxglove_live import serve
    return serve(_load(args.cell), address=args.address, port=args.port, operator=args.operator)


def _certs(args: argparse.Namespace) -> int:
    from skillcell.bus.certs import write_certs
    cell = _load(args.cell)
    tls = cell.bus.tls
    if tls is None:
        raise SkillcellError("the cell is not secured: give it a bus.tls section (README, "
                             "'A secured cell')", path=cell.path, field="/bus/tls")
    out = args.out or tls.certs
    names = [*tls.identities.values(), *cell.bus.operators]
    done = write_certs(out, cell.name, names, args.host, args.days)
    for what, paths in done.items():
        for path in paths:
            print(f"{what:<7} {path} and {path.with_suffix('.key').name} (CN {path.stem})")
    print(f"CA {out / 'ca.pem'}; its key {out / 'ca.key'} signs new certificates: "
          "keep it off the cell")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from skillcell import operate
    cell = _load(args.cell) if args.cell else None
    return operate.replay_log(args.log, cell, speed=args.speed, keys=args.keys, printing=args.printing,
                              wait=args.wait)


def _log_repair(args: argparse.Namespace) -> int:
    from skillcell.mcapfiles import repair
    if args.in_place and args.out is not None:
        raise SkillcellError("--in-place and --out exclude each other")
    out, recovery = repair(args.path, args.out, in_place=args.in_place)
    print(f"{args.path}: {recovery.describe()}; written whole to {out}")
    return 0


def _log_scene(args: argparse.Namespace) -> int:
    from skillcell.bus.foxglove_recording import write_scene
    from skillcell.demonstrations import read_demonstrations, read_meta
    cell = _load(args.cell or read_meta(args.path)["cell"])
    demos = read_demonstrations(args.path, skill=args.skill)
    if not demos:
        raise SkillcellError(f"no demonstrations{' of ' + args.skill if args.skill else ''} in "
                             f"the recording", path=args.path)
    out = args.out or args.path.with_name(f"{args.path.stem}.scene.mcap")
    counts = write_scene(cell, demos, out)
    print(f"{out}: {len(demos)} demonstrations of {cell.name}; "
          + ", ".join(f"{n} on {topic}" for topic, n in counts.items()))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.task == "report":
        return _bench_report(args)
    if args.paths:
        given = " ".join(map(str, args.paths))
        raise SkillcellError(f"bench {args.task} takes no more arguments (given {given}); only "
                             "bench report DIR [REPORT ...] does")
    _choose_planners(args)
    with _executor(args) as args.executor_used:
        if args.task == "all":
            return _bench_all(args)
        from skillcell.planning import benchmark
        report = _bench_task(args.task, args, args.out)
        _write_json(args.json, report)
        print(benchmark.table(report))
        _bench_figures(args.out or Path("runs") / report["cell"])
        _say_nodes(args.executor_used)
    return 0


def _choose_planners(args: argparse.Namespace) -> None:
    """``args.planners`` from ``--planners`` or ``--baselines`` (said to be deprecated), and
    ``args.baselines`` the planners but the GTN; says which ones a default leaves out."""
    from skillcell.planning import comparison
    if args.baselines is not None:
        print("skillcell: warning: --baselines is deprecated: use --planners gtn,NAMES",
              file=sys.stderr)
    given = args.planners
    args.planners = comparison.chosen(args.planners, args.baselines)
    args.baselines = args.planners[1:]
    left = [p for p in comparison.PLANNERS if p not in args.planners]
    if given is None and left:
        print(f"planners: {', '.join(args.planners)} (not installed: {', '.join(left)}; they "
              "need the baselines extra)", flush=True)


def _bench_figures(out: Path) -> None:
    """One task's figures beside its report ``out/report.json`` (:func:`summary.figures`), if
    matplotlib is installed, else a warning naming the extra."""
    from skillcell.planning import summary
    if not summary.can_plot():
        print(f"skillcell: warning: no PNG figures: {summary.NO_PLOT}", file=sys.stderr)
        return
    written = summary.figures(summary.load([out / "report.json"]), out)
    print("wrote " + ", ".join(map(str, written)))


def _executor(args: argparse.Namespace):
    """The executor ``--executor``, ``--jobs`` and ``--ray-address`` ask for."""
    from skillcell.planning.executors import ProcessExecutor, RayExecutor
    if args.executor == "ray":
        return RayExecutor(args.ray_address, args.jobs)
    if args.ray_address is not None:
        raise SkillcellError("--ray-address is for --executor ray", field="--ray-address",
                             value=args.ray_address)
    return ProcessExecutor(args.jobs or 2)


def _say_nodes(executor) -> None:
    """With Ray, how many problems each node solved."""
    nodes = getattr(executor, "nodes", None)
    if nodes:
        print(f"Ray: {executor.workers} workers; problems solved per node: "
              + ", ".join(f"{node[:8]} {n}" for node, n in nodes.most_common()))


def perception_options(noise: str | None, latency: str | None) -> dict[str, float]:
    """A ``driver/perception`` section (m, rad, s) from ``--perception-noise MM,DEG`` and
    ``--perception-latency MS`` (either None: not given)."""
    raw: dict[str, float] = {}
    for option, text, names, scales, form in (
            ("--perception-noise", noise, ("position_noise", "angle_noise"), (1e-3, np.pi / 180),
             "MM,DEG: two numbers separated by a comma"),
            ("--perception-latency", latency, ("latency",), (1e-3,), "MS: one number")):
        if text is None:
            continue
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) != len(names) or not np.isfinite(values).all():
            raise SkillcellError(f"expected {form}", field=option, value=text)
        raw |= {n: v * k for n, v, k in zip(names, values, scales, strict=True)}
    return raw


def _bench_task(task: str, args: argparse.Namespace, out: Path | None) -> dict:
    """One task's benchmark (``out`` default runs/<cell>); returns its report."""
    from skillcell.config import load_cell, with_perception
    from skillcell.planning import benchmark
    from skillcell.plugins import load_skills
    from skillcell.shipped import cell_path, recording_of
    path = cell_path(task)
    cell = load_cell(path)
    perception = perception_options(args.perception_noise, args.perception_latency)
    if perception:
        cell = with_perception(cell, perception, "--perception-noise/--perception-latency")
    out = out or Path("runs") / cell.name
    train = args.train if args.train is not None else benchmark.PAPER.get(cell.name, (100,))[0]
    print(f"{cell.name}: {train} training and {args.validation} validation problems "
          f"(seed {args.seed}); files in {out}/", flush=True)
    if not cell.driver.perception.exact():
        print(f"perception of the object poses: {cell.driver.perception.describe()}", flush=True)
    t0 = time.perf_counter()
    if args.skills == "recording":   # demonstrations to bundles, as the paper's Alg. 1 starts
        from skillcell.skills.bundle import load_bundle
        from skillcell.skills.library import learn_recordings
        recording = args.recording or recording_of(path, cell.name)
        learned = learn_recordings([recording], out / "skills", ee_symmetry=cell.robot.ee_symmetry,
                                   precondition_components=cell.precondition_components())
        bundles = {b.name: load_bundle(b) for b in learned}
        missing = [s for s in cell.skills if s not in bundles]
        if missing:
            raise SkillcellError(f"{recording} has no demonstrations of {', '.join(missing)}")
    else:
        bundles = load_skills(cell)
    t_skills = time.perf_counter() - t0
    return benchmark.run(cell, bundles, out, train=train, validation=args.validation,
                         seed=args.seed, executor=args.executor_used, resume=args.resume,
                         expansions=args.expansions,
                         time_limit=args.time_limit,
                         progress=not args.quiet, baselines=args.baselines,
                         completion=args.completion, practice=args.practice or 0,
                         hb_mp_expansions=args.hb_mp_expansions,
                         hb_lfd_expansions=args.hb_lfd_expansions,
                         extra={"skills_from": args.skills, "t_skills_s": t_skills})


def _bench_all(args: argparse.Namespace) -> int:
    """The four tasks in turn; exit status 0 if every one ran to its report, else 1."""
    from skillcell.config import load_cell
    from skillcell.planning import benchmark, summary
    from skillcell.shipped import SHORT_NAMES, cell_path
    if args.recording is not None:
        raise SkillcellError("--recording names one task's recording: not with bench all")
    out = args.out or Path("runs") / "bench-all"
    tasks = [(task, load_cell(cell_path(task)).name) for task in SHORT_NAMES]
    if not summary.can_plot():
        print(f"skillcell: warning: no PNG figures: {summary.NO_PLOT}, then skillcell bench "
              f"report {out}", file=sys.stderr)
    options = {"train": "the paper's" if args.train is None else args.train,
               "validation": args.validation, "seed": args.seed,
               "jobs": args.executor_used.workers, "executor": args.executor,
               "expansions": args.expansions, "time_limit": args.time_limit,
               "skills": args.skills,
               "planners": list(args.planners),
               **({"completion_s": args.completion} if args.completion is not None else {}),
               **({"practice": args.practice} if args.practice else {})}

    def one(task: str) -> dict:
        report = _bench_task(task, args, out / dict(tasks)[task])
        print(benchmark.table(report), flush=True)
        return report

    result = summary.run_tasks(tasks, one, out, options, say=lambda line: print(line, flush=True))
    _write_json(args.json, result)
    _bench_outputs(result, out)
    _say_nodes(args.executor_used)
    failed = [e["task"] for e in result["tasks"] if e["status"] != "ok"]
    print(f"{len(tasks) - len(failed)} of {len(tasks)} tasks ran to their report"
          + (f" ({', '.join(failed)} failed)" if failed else "")
          + f", in {result['seconds']:.0f} s")
    return 0 if result["all_succeeded"] else 1


def _bench_report(args: argparse.Namespace) -> int:
    """``bench report DIR [REPORT ...]``: the summary, table and figures again from reports."""
    from skillcell.planning import summary
    if not args.paths:
        raise SkillcellError("bench report needs the directory: bench report DIR [REPORT ...]")
    out, *sources = args.paths
    result = summary.load(sources or [out / "report.json"])
    return _bench_outputs(result, out, figures_needed=True)


def _bench_outputs(result: dict, out: Path, figures_needed: bool = False) -> int:
    """Write and print the summary's table, and its figures if matplotlib is installed (an error
    if ``figures_needed``)."""
    from skillcell.planning import summary
    written = summary.save(result, out)
    print(summary.markdown_table(result))
    if summary.can_plot() or figures_needed:
        written += summary.figures(result, out)
    else:
        print(f"skillcell: warning: no PNG figures: {summary.NO_PLOT}, then skillcell bench "
              f"report {out}", file=sys.stderr)
    print("wrote " + ", ".join(map(str, written)))
    return 0


def _write_json(path: Path | None, data: dict) -> None:
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def _explain(args: argparse.Namespace) -> int:
    from skillcell.planning.explain import explain_episodes
    print(explain_episodes(args.episodes, problem=args.problem, failed_only=args.failed))
    return 0


def _plugins(args: argparse.Namespace) -> int:
    from skillcell.plugins import inventory
    records = inventory()
    if args.json:
        print(json.dumps([r.to_dict() for r in records], indent=1))
        return 0
    groups: dict[str, list] = {}
    for r in records:
        groups.setdefault(r.group, []).append(r)
    for group, rows in groups.items():
        print(f"{group} ({len(rows)})")
        for r in rows:
            status = "ok" if r.loaded else f"FAILED: {r.error}"
            print(f"  {r.name:<28} {r.distribution:<24} {r.value}  {status}")
    failed = [r for r in records if not r.loaded]
    print(f"{len(records)} plugins, {len(failed)} failed to load")
    return 0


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
