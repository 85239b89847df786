"""The skill bundle: everything learned about one skill (paper eq. 1), and what planners ask of it.

A bundle is a directory, format version 1:

- ``skill.json``: the manifest, checked against ``schemas/skill-bundle.schema.json``: the skill,
  its objects and task-parameter frames, the admissible range of each free parameter (what the
  demonstrations covered), the end effector's symmetry, the three model files with their SHA-256,
  and provenance (which recordings and their hash, the demonstrations' seeds, the learning seed,
  the skillcell version, the learning time);
- ``trajectory.zip`` (TP-HSMM), ``precondition.zip`` and ``effect.zip`` (TP-GMMs): model archives
  (:mod:`skillcell.models.storage`).

:func:`learn_skill` learns one from demonstrations, :meth:`SkillBundle.save` writes it (to a
temporary directory renamed into place, so a bundle is never half-written) and :func:`load_bundle`
reads it, refusing with a :class:`~skillcell.errors.SkillcellError` that names the file, the
field and the value.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell import __version__
from skillcell.demonstrations import Demonstration
from skillcell.errors import SkillcellError
from skillcell.models.hsmm import TPHSMM
from skillcell.models.storage import load_model, save_model
from skillcell.models.tpgmm import TPGMM
from skillcell.parsing import SMALL_BYTES, parse_json, read_bytes
from skillcell.schema import validate
from skillcell.skills.conditions import ConditionModel, learn_effect, learn_precondition, state_vector
from skillcell.skills.trajectory import DEFAULT_COMPONENTS, ROBOT, TrajectoryModel, learn_trajectory
from skillcell.state import CellState

FORMAT = "skillcell-skill-bundle"
FORMAT_VERSION = 1
MANIFEST = "skill.json"
MODEL_FILES = {"trajectory": "trajectory.zip", "precondition": "precondition.zip", "effect": "effect.zip"}


@dataclass(frozen=True)
class FreeRange:
    """The admissible range of a free parameter: the box of its frame's positions (3, 2) (m,
    world) and the interval of its heading about world z (2,) (rad) over the demonstrations."""

    name: str
    position: np.ndarray
    yaw: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "position": self.position.tolist(), "yaw": self.yaw.tolist()}


@dataclass(frozen=True)
class SkillBundle:
    """One learned skill: its trajectory, precondition and effect models and their provenance."""

    name: str
    objects: tuple[str, ...]
    frames: tuple[str, ...]
    free: tuple[FreeRange, ...]
    ee_symmetry: int
    trajectory: TrajectoryModel
    precondition: ConditionModel
    effect: ConditionModel
    provenance: dict[str, Any]

    # -- what planners ask ----------------------------------------------------------------------
    def given_frames(self, state: CellState, robot_base: np.ndarray) -> dict[str, np.ndarray]:
        """The task parameters the state gives: the robot base (7,) and each involved object's pose."""
        missing = [o for o in self.objects if o not in state.objects]
        if missing:
            raise SkillcellError(f"skill {self.name} involves {', '.join(missing)}, absent from the state")
        return {ROBOT: np.asarray(robot_base, float), **{o: state.objects[o] for o in self.objects}}

    def frames_for(self, state: CellState, robot_base: np.ndarray,
                   free: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """All task parameters: those the state gives and the free ones, name -> (7,) pose."""
        free = dict(free or {})
        unknown = sorted(set(free) - {f.name for f in self.free})
        missing = [f.name for f in self.free if f.name not in free]
        if unknown or missing:
            raise SkillcellError(f"skill {self.name} takes free parameters {[f.name for f in self.free]}; "
                                 f"got {sorted(free)}")
        return self.given_frames(state, robot_base) | {k: np.asarray(v, float) for k, v in free.items()}

    def state_vector(self, state: CellState) -> np.ndarray:
        """``(8 + 7 n,)`` the state as the condition models see it: ee, gap, involved objects."""
        return state_vector(state.ee, state.gripper, state.objects, self.objects)

    def precondition_log_likelihood(self, state: CellState, robot_base: np.ndarray) -> float:
        """log gamma_1(state) (nats): how likely the state is as a start of this skill."""
        frames = self.given_frames(state, robot_base)
        return self.precondition.log_likelihood(self.state_vector(state), frames)

    def confidence(self, state: CellState, robot_base: np.ndarray) -> float:
        """In [0, 1], comparable across skills: how typical the state is of this skill's starts
        (see :mod:`skillcell.skills.conditions`); ``-log`` of it serves as a search cost."""
        return self.precondition.confidence(self.state_vector(state), self.given_frames(state, robot_base))

    def predict_effect(self, state: CellState, robot_base: np.ndarray,
                       free: Mapping[str, np.ndarray] | None = None) -> CellState:
        """The expected state after the skill (mean of gamma_T in these task parameters): the
        involved objects and the end effector move, the rest stays."""
        s = self.effect.predict(self.frames_for(state, robot_base, free))
        poses = dict(state.objects)
        for i, o in enumerate(self.objects):
            p = s[8 + 7 * i:15 + 7 * i].copy()
            p[3:] /= np.linalg.norm(p[3:])
            poses[o] = p
        ee = s[:7].copy()
        ee[3:] /= np.linalg.norm(ee[3:])
        return CellState(t=state.t, joints=state.joints, ee=ee, gripper=float(s[7]),
                         gripper_command=float(s[7]), grasped=state.grasped, objects=poses)

    def references(self, state: CellState, robot_base: np.ndarray,
                   free: Mapping[str, np.ndarray] | None = None) -> Iterator[np.ndarray]:
        """References (T, 8) from the state on, to try in order (:meth:`TrajectoryModel.references`)."""
        x_now = np.r_[state.ee, state.gripper_command]
        frames = self.frames_for(state, robot_base, free)
        return self.trajectory.references(x_now, frames, holding=state.grasped)

    # -- files ------------------------------------------------------------------------------------
    def manifest(self, files: Mapping[str, str]) -> dict[str, Any]:
        """The manifest for model files ``kind -> sha256``."""
        models = {"trajectory": self.trajectory, "precondition": self.precondition, "effect": self.effect}
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "skill": self.name,
            "objects": list(self.objects), "frames": list(self.frames),
            "free": [f.to_dict() for f in self.free], "ee_symmetry": self.ee_symmetry,
            "dt": self.trajectory.dt,
            "models": {kind: {"file": MODEL_FILES[kind], "sha256": files[kind], "frames": list(m.frames),
                              "components": _components(m)} for kind, m in models.items()},
            "provenance": self.provenance,
        }

    def save(self, directory: str | Path) -> Path:
        """Write the bundle to ``directory`` (replacing one there), atomically."""
        directory = Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        tmp = directory.parent / f".{directory.name}.{secrets.token_hex(8)}.tmp"
        tmp.mkdir()
        try:
            files = {}
            models = {"trajectory": self.trajectory.model, "precondition": self.precondition.model,
                      "effect": self.effect.model}
            for kind, model in models.items():
                path = save_model(tmp / MODEL_FILES[kind], model, meta={"skill": self.name, "kind": kind})
                files[kind] = _sha256(path)
            manifest = self.manifest(files)
            validate(manifest, "skill-bundle", path=directory / MANIFEST, what="manifest to write:")
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
            if directory.exists():
                old = directory.parent / f".{directory.name}.{secrets.token_hex(8)}.old"
                os.replace(directory, old)
                os.replace(tmp, directory)
                shutil.rmtree(old)
            else:
                os.replace(tmp, directory)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return directory


def _components(m: TrajectoryModel | ConditionModel) -> int:
    model = m.model
    return model.tpgmm.n_components if isinstance(model, TPHSMM) else model.n_components


def _sha256(path: Path) -> str:
    return hashlib.sha256(read_bytes(path, "model archive")).hexdigest()


def _free_ranges(demos: Sequence[Demonstration]) -> tuple[FreeRange, ...]:
    out = []
    for name in demos[0].free:
        poses = np.array([d.frames[name] for d in demos])
        yaw = Rotation.from_quat(poses[:, 3:]).as_euler("ZYX")[:, 0]
        out.append(FreeRange(name, np.c_[poses[:, :3].min(0), poses[:, :3].max(0)],
                             np.array([yaw.min(), yaw.max()])))
    return tuple(out)


def learn_skill(demos: Sequence[Demonstration], *, recordings: Sequence[Mapping[str, Any]] = (),
                ee_symmetry: int = 1, n_components: int = DEFAULT_COMPONENTS,
                precondition_components: int | None = None, seed: int = 0) -> SkillBundle:
    """Learn the bundle of one skill from its demonstrations (at least three); ``recordings``
    (file name, sha256, ...) go into the provenance. ``precondition_components``: see
    :func:`~skillcell.skills.conditions.learn_precondition`."""
    if ee_symmetry < 1:
        raise SkillcellError(f"the end effector's symmetry must be at least 1, got {ee_symmetry}")
    t0 = time.perf_counter()   # learn_trajectory refuses too few demonstrations, naming the skill
    trajectory = learn_trajectory(demos, n_components=n_components, ee_symmetry=ee_symmetry, seed=seed)
    t1 = time.perf_counter()
    precondition = learn_precondition(demos, n_components=precondition_components,
                                      ee_symmetry=ee_symmetry, seed=seed)
    t2 = time.perf_counter()
    effect = learn_effect(demos, ee_symmetry=ee_symmetry, seed=seed)
    t3 = time.perf_counter()
    d = demos[0]
    provenance = {
        "recordings": [dict(r) for r in recordings], "demonstrations": len(demos),
        "demonstration_seeds": [int(x.seed) for x in demos], "seed": seed,
        "skillcell_version": __version__,
        "learning_s": {"trajectory": t1 - t0, "precondition": t2 - t1, "effect": t3 - t2},
    }
    return SkillBundle(d.skill, tuple(d.objects), tuple(d.frames), _free_ranges(demos), ee_symmetry,
                       trajectory, precondition, effect, provenance)


def load_bundle(directory: str | Path) -> SkillBundle:
    """Read the bundle in ``directory``."""
    directory = Path(directory)
    path = directory / MANIFEST
    if not directory.is_dir():
        raise SkillcellError("no such skill bundle (a directory with skill.json)", path=directory)
    if not path.is_file():
        raise SkillcellError(f"not a skill bundle: it has no {MANIFEST}", path=directory)
    manifest = parse_json(read_bytes(path, "skill bundle manifest", SMALL_BYTES), path)
    if isinstance(manifest, dict):
        if manifest.get("format") not in (None, FORMAT):
            raise SkillcellError(f"not a skill bundle (format should be {FORMAT!r})", path=path,
                                 field="/format", value=manifest.get("format"))
        version = manifest.get("format_version")
        if isinstance(version, int) and not isinstance(version, bool) and version != FORMAT_VERSION:
            raise SkillcellError(f"format version {version} is not supported: this skillcell {__version__} "
                                 f"reads version {FORMAT_VERSION}", path=path, field="/format_version",
                                 value=version)
    validate(manifest, "skill-bundle", path=path, what="does not match its schema:")
    models = {}
    for kind, spec in manifest["models"].items():
        file = directory / spec["file"]
        if not file.is_file():
            raise SkillcellError(f"the {kind} model file {spec['file']} is missing", path=path,
                                 field=f"/models/{kind}/file", value=spec["file"])
        if _sha256(file) != spec["sha256"]:
            raise SkillcellError(f"{spec['file']} does not match its checksum (altered or corrupt)",
                                 path=path, field=f"/models/{kind}/sha256")
        models[kind] = load_model(file, kind="tphsmm" if kind == "trajectory" else "tpgmm")
    name, objects, sym = manifest["skill"], tuple(manifest["objects"]), manifest["ee_symmetry"]
    frames_of = {kind: tuple(spec["frames"]) for kind, spec in manifest["models"].items()}
    trajectory = TrajectoryModel(name, models["trajectory"], frames_of["trajectory"], manifest["dt"], sym)
    conditions = {k: ConditionModel(name, objects, tuple(manifest["models"][k]["frames"]), models[k], sym)
                  for k in ("precondition", "effect")}
    for kind, model, dim in (("trajectory", models["trajectory"].tpgmm, 8),
                             ("precondition", conditions["precondition"].model, 8 + 7 * len(objects)),
                             ("effect", conditions["effect"].model, 8 + 7 * len(objects))):
        assert isinstance(model, TPGMM)
        frames = manifest["models"][kind]["frames"]
        if model.n_frames != len(frames) or model.dim != dim:
            raise SkillcellError(
                f"the {kind} model has {model.n_frames} frames of dimension {model.dim}; the manifest "
                f"says {len(frames)} frames of a skill with {len(objects)} objects (dimension {dim})",
                path=path, field=f"/models/{kind}/frames", value=frames)
    free = tuple(FreeRange(f["name"], np.array(f["position"], float), np.array(f["yaw"], float))
                 for f in manifest["free"])
    return SkillBundle(name, objects, tuple(manifest["frames"]), free, sym, trajectory,
                       conditions["precondition"], conditions["effect"], manifest["provenance"])
