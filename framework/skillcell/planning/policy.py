"""Learned policies, the paper's MLP and NPI baselines (Sec. VI-C): networks mapping the observed
state and the goal to the next skill (a class: a skill of the cell, or the end) and its free
parameters (regression), trained supervised on the plan dataset Xi. Needs PyTorch (CPU).

Features, fixed by the cell config: the end effector's pose (7,) and gap (1,) and each object's
pose (7,), then each object's goal pose (7,) and a flag (1,; zeros where the goal does not name
it); poses in the world, quaternions with ``qw >= 0``. A free parameter is regressed as the
frame (7,) the plan dataset gives it (the pose it asks of the carried object) and made a free
value as the GTN makes one (:func:`~skillcell.planning.gtn.free_value`). Inputs and targets are
standardised by the training set. The MLP is three linear layers (ReLU between) on (state,
goal); the NPI one LSTM layer over the last ``MEMORY`` steps, each (state, goal, skill run
before it: the start for the first), and a linear layer. Both output a score per class and a
frame per free parameter of every skill; the loss is the paper's MSE between target and
prediction: over the class scores against the one-hot class taken and the taken skill's
standardised frames. Training stops when the loss over the training set is below ``LOSS_GOAL``
after an epoch, or after ``MAX_EPOCHS``; the next skill is the class scored highest.

File: a zip of ``header.json`` (format ``skillcell-policy`` version 1,
``schemas/policy.schema.json``) and ``weights.pt`` (the torch state dict, its SHA-256 in the
header); :func:`load_policy` refuses a damaged or mismatched file naming the field.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import time
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.parsing import MAX_BYTES, parse_json
from skillcell.planning.baselines import MLP, NO_TORCH, NPI, POLICIES, PolicyDecision
from skillcell.planning.gtn import END, START, free_value
from skillcell.planning.problems import Problem
from skillcell.planning.search import Plan
from skillcell.schema import validate
from skillcell.state import CellState, canonical_pose

try:
    import torch
    from torch import nn
except ModuleNotFoundError as e:
    raise ModuleNotFoundError(NO_TORCH) from e

FORMAT = "skillcell-policy"
FORMAT_VERSION = 1
HEADER, WEIGHTS = "header.json", "weights.pt"
MEMORY = 5          # steps the NPI sees, the current one included (the paper's memory)
HIDDEN = 128        # units of each hidden layer
LOSS_GOAL = 1e-4    # the paper's stopping rule: training loss below this ...
MAX_EPOCHS = 500    # ... or this many epochs
BATCH = 32          # samples per gradient step
LEARNING_RATE = 3e-3  # Adam's, at the first epoch
DECAY = 0.995         # the learning rate's factor per epoch
SPREAD_FLOOR = 1e-3   # a feature spread less than this over the training set is not scaled
FRAME = 7             # numbers of a free parameter's frame


@dataclass(frozen=True)
class Slot:
    """Where free parameter ``param`` of ``skill`` sits in the regression output."""

    skill: str
    param: str
    start: int


@dataclass
class Samples:
    """Training samples: inputs (N, T, D) (T = 1 for the MLP), class indices (N,), standardised
    frame targets (N, P) and the mask (N, P) of those the target skill has."""

    inputs: np.ndarray
    classes: np.ndarray
    targets: np.ndarray
    mask: np.ndarray


class Features:
    """A cell's encoding of states, goals and previous skills (see the module)."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.objects = tuple(cell.objects)
        self.classes = (*cell.skills, END)
        self.previous = (START, *cell.skills)
        named = [(s, p.name) for s in cell.skills for p in cell.skill(s).free]
        self.slots = tuple(Slot(s, p, FRAME * i) for i, (s, p) in enumerate(named))
        self.state_dim = 8 + 7 * len(self.objects)
        self.goal_dim = 8 * len(self.objects)
        self.params = FRAME * len(self.slots)
        self.outputs = len(self.classes) + self.params

    def state_goal(self, state: CellState, goal: Mapping[str, np.ndarray]) -> np.ndarray:
        """The (state, goal) features (state_dim + goal_dim,)."""
        parts = [canonical_pose(state.ee), [state.gripper]]
        parts += [canonical_pose(state.objects[o]) for o in self.objects]
        for o in self.objects:
            parts.append(np.r_[canonical_pose(goal[o]), 1.0] if o in goal else np.zeros(8))
        return np.concatenate(parts)

    def previous_one_hot(self, skill: str) -> np.ndarray:
        return np.eye(len(self.previous))[self.previous.index(skill)]

    def slot(self, skill: str, param: str) -> Slot:
        return next(s for s in self.slots if (s.skill, s.param) == (skill, param))


class MLPNet(nn.Module):
    """Three linear layers, ReLU between: (B, 1, D) inputs to (B, outputs)."""

    def __init__(self, inputs: int, hidden: int, outputs: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(),
                                    nn.Linear(hidden, hidden), nn.ReLU(),
                                    nn.Linear(hidden, outputs))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x[:, -1])


class NPINet(nn.Module):
    """One LSTM layer over (B, T, D) inputs, its last output through a linear layer to
    (B, outputs)."""

    def __init__(self, inputs: int, hidden: int, outputs: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(inputs, hidden, batch_first=True)
        self.head = nn.Linear(hidden, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(x)
        return self.head(out[:, -1])


NETWORKS = {MLP: MLPNet, NPI: NPINet}
MEMORIES = {MLP: 1, NPI: MEMORY}


@dataclass
class Scaling:
    """Standardisation, ``(x - mean) / scale``, of the (state, goal) inputs and frame targets."""

    input_mean: np.ndarray
    input_scale: np.ndarray
    target_mean: np.ndarray
    target_scale: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        return {k: v.tolist() for k, v in vars(self).items()}


class Policy:
    """A trained MLP or NPI for ``cell``: :meth:`decide`, :meth:`save`; ``training`` says how it
    was trained (the stopping rule, the loss, per epoch the loss, next-skill accuracy and
    frame error), ``provenance`` where its plans came from."""

    def __init__(self, cell: Cell, kind: str, net: nn.Module, scaling: Scaling, hidden: int,
                 training: dict[str, Any], provenance: dict[str, Any]) -> None:
        self.cell, self.kind, self.net, self.scaling = cell, kind, net.eval(), scaling
        self.features = Features(cell)
        self.hidden, self.memory = hidden, MEMORIES[kind]
        self.training, self.provenance = training, provenance

    def inputs(self, history: Sequence[tuple[str, CellState]],
               goal: Mapping[str, np.ndarray]) -> np.ndarray:
        """The network's input (T, D) for the last ``memory`` steps of ``history``, left-padded
        with zeros (the NPI's steps carry the skill run before each)."""
        return window(self.features, self.scaling, self.kind, history[-self.memory:], goal)

    def decide(self, history: Sequence[tuple[str, CellState]],
               goal: Mapping[str, np.ndarray]) -> PolicyDecision:
        """The next skill after ``history`` (``(skill run before, observed state)`` pairs, oldest
        first, ``START`` first) towards ``goal`` (object -> (7,) pose): the class scored highest,
        and its free values from the regressed frames."""
        t0 = time.perf_counter()
        x = torch.as_tensor(self.inputs(history, goal)[None], dtype=torch.float32)
        with torch.inference_mode(), _one_thread():
            out = self.net(x)[0].double().numpy()
        f = self.features
        scores = out[:len(f.classes)]
        skill = f.classes[int(np.argmax(scores))]
        frames = self.scaling.target_mean + self.scaling.target_scale * out[len(f.classes):]
        state = history[-1][1]
        free = {}
        if skill != END:
            for param in self.cell.skill(skill).free:
                s = f.slot(skill, param.name)
                frame = frames[s.start:s.start + FRAME]
                free[param.name] = free_value(self.cell, skill, param.name, frame, state)
        return PolicyDecision(self.kind, history[-1][0], skill, free,
                              {c: float(v) for c, v in zip(f.classes, scores, strict=True)},
                              time.perf_counter() - t0)

    def header(self, weights: bytes, tensors: Mapping[str, Sequence[int]]) -> dict[str, Any]:
        """The file's header for the state dict's bytes ``weights``, its ``tensors``' shapes."""
        f = self.features
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": self.kind,
                "cell": self.cell.name, "skillcell_version": __version__,
                "torch_version": torch.__version__, "classes": list(f.classes),
                "previous": list(f.previous), "objects": list(f.objects),
                "slots": [{"skill": s.skill, "param": s.param, "start": s.start} for s in f.slots],
                "network": {"inputs": input_dim(f, self.kind), "hidden": self.hidden,
                            "outputs": f.outputs, "memory": self.memory},
                "scaling": self.scaling.to_dict(), "training": self.training,
                "provenance": self.provenance,
                "weights": {"file": WEIGHTS, "sha256": hashlib.sha256(weights).hexdigest(),
                            "tensors": {k: list(v) for k, v in tensors.items()}}}

    def save(self, path: str | Path) -> Path:
        """Write the policy to ``path`` (a zip, see the module), atomically."""
        path = Path(path)
        buf = io.BytesIO()
        state = self.net.state_dict()
        torch.save(state, buf)
        header = self.header(buf.getvalue(), {k: tuple(v.shape) for k, v in state.items()})
        validate(header, "policy", path=path, what=f"{HEADER} to write:")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(_member_info(HEADER), json.dumps(header, indent=1, allow_nan=False))
            z.writestr(_member_info(WEIGHTS), buf.getvalue())
        os.replace(tmp, path)
        return path


def input_dim(features: Features, kind: str) -> int:
    """The network's input width: (state, goal), and for the NPI the skill run before."""
    extra = len(features.previous) if kind == NPI else 0
    return features.state_dim + features.goal_dim + extra


def window(features: Features, scaling: Scaling, kind: str,
           steps: Sequence[tuple[str, CellState]], goal: Mapping[str, np.ndarray]) -> np.ndarray:
    """The standardised input (MEMORIES[kind], D) of ``steps`` (the last ones of a history),
    left-padded with zero rows."""
    rows = []
    for before, state in steps:
        x = (features.state_goal(state, goal) - scaling.input_mean) / scaling.input_scale
        rows.append(np.r_[x, features.previous_one_hot(before)] if kind == NPI else x)
    out = np.zeros((MEMORIES[kind], input_dim(features, kind)))
    out[len(out) - len(rows):] = rows
    return out


# -- learning -----------------------------------------------------------------------------------
def _histories(plans: Sequence[tuple[Problem, Plan]]
               ) -> Iterator[tuple[list[tuple[str, CellState]], Mapping[str, np.ndarray], str,
                                   Mapping[str, np.ndarray]]]:
    """Each decision of each plan: the history up to it, the goal, the class taken, its frames."""
    for problem, plan in plans:
        states = [plan.initial, *(s.state for s in plan.steps)]
        before = [START, *plan.skills]
        history = list(zip(before, states, strict=True))
        for k in range(len(states)):
            step = plan.steps[k] if k < len(plan.steps) else None
            yield (history[:k + 1], problem.goal, END if step is None else step.skill,
                   {} if step is None else step.frames)


def _scaling(features: Features, plans: Sequence[tuple[Problem, Plan]]) -> Scaling:
    """The training set's mean and spread of every input and of every frame target."""
    inputs, targets = [], {s: [] for s in features.slots}
    for history, goal, skill, frames in _histories(plans):
        inputs.append(features.state_goal(history[-1][1], goal))
        for name, frame in frames.items():
            targets[features.slot(skill, name)].append(canonical_pose(frame))
    x = np.asarray(inputs)
    mean, scale = np.zeros(features.params), np.ones(features.params)
    for s, rows in targets.items():
        if rows:
            mean[s.start:s.start + FRAME] = np.mean(rows, axis=0)
            scale[s.start:s.start + FRAME] = _spread(np.asarray(rows))
    return Scaling(x.mean(axis=0), _spread(x), mean, scale)


def _spread(x: np.ndarray) -> np.ndarray:
    s = x.std(axis=0)
    return np.where(s > SPREAD_FLOOR, s, 1.0)


def samples(features: Features, scaling: Scaling, kind: str,
            plans: Sequence[tuple[Problem, Plan]]) -> Samples:
    """Every decision of ``plans`` as a training sample (see :class:`Samples`)."""
    inputs, classes, targets, mask = [], [], [], []
    for history, goal, skill, frames in _histories(plans):
        inputs.append(window(features, scaling, kind, history[-MEMORIES[kind]:], goal))
        classes.append(features.classes.index(skill))
        t, m = np.zeros(features.params), np.zeros(features.params)
        for name, frame in frames.items():
            s = features.slot(skill, name)
            part = slice(s.start, s.start + FRAME)
            t[part] = ((canonical_pose(frame) - scaling.target_mean[part])
                       / scaling.target_scale[part])
            m[part] = 1.0
        targets.append(t)
        mask.append(m)
    return Samples(np.asarray(inputs), np.asarray(classes), np.asarray(targets), np.asarray(mask))


def _losses(out: torch.Tensor, classes: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor,
            n_classes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The loss (the mean squared error over every class output against the one-hot target and
    every masked frame output against its target) and its frame part alone (over the masked)."""
    one_hot = nn.functional.one_hot(classes, n_classes).to(out.dtype)
    class_err = ((out[:, :n_classes] - one_hot) ** 2).sum()
    frame_err = ((out[:, n_classes:] - targets) ** 2 * mask).sum()
    count = mask.sum()
    return ((class_err + frame_err) / (one_hot.numel() + count),
            frame_err / count.clamp(min=1.0))


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """Torch on one thread while inside, the setting restored after: networks this small lose
    more to threads waiting on each other (the more so on a loaded machine) than they gain."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@contextlib.contextmanager
def _deterministic() -> Iterator[None]:
    """Deterministic algorithms on one thread while inside; the settings restored after."""
    strict = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        with _one_thread():
            yield
    finally:
        torch.use_deterministic_algorithms(strict)


def learn_policy(cell: Cell, kind: str, plans: Sequence[tuple[Problem, Plan]],
                 provenance: Mapping[str, Any] | None = None, *, seed: int = 0,
                 hidden: int = HIDDEN, max_epochs: int = MAX_EPOCHS,
                 loss_goal: float = LOSS_GOAL) -> Policy:
    """Train a policy of ``kind`` (``mlp`` or ``npi``) for ``cell`` on ``plans`` (see the module):
    Adam (its rate ``LEARNING_RATE`` times ``DECAY`` per epoch), mini-batches of ``BATCH`` in an
    order drawn from ``seed``, until the loss over the training set is below ``loss_goal`` after
    an epoch or after ``max_epochs``; the network's initial weights are drawn from ``seed``."""
    if kind not in POLICIES:
        raise SkillcellError(f"no policy kind {kind!r} (kinds: {', '.join(POLICIES)})")
    if not plans:
        raise SkillcellError(f"no plans to train the {kind} policy on")
    t0 = time.perf_counter()
    features = Features(cell)
    scaling = _scaling(features, plans)
    data = samples(features, scaling, kind, plans)
    x = torch.as_tensor(data.inputs, dtype=torch.float32)
    y = torch.as_tensor(data.classes, dtype=torch.int64)
    t = torch.as_tensor(data.targets, dtype=torch.float32)
    m = torch.as_tensor(data.mask, dtype=torch.float32)
    n_classes = len(features.classes)
    history: dict[str, list[float]] = {"loss": [], "accuracy": [], "frame_mse": []}
    with _deterministic():
        torch.manual_seed(seed)
        net = NETWORKS[kind](x.shape[2], hidden, features.outputs)
        optimiser = torch.optim.Adam(net.parameters(), lr=LEARNING_RATE)
        decay = torch.optim.lr_scheduler.ExponentialLR(optimiser, DECAY)
        order = torch.Generator().manual_seed(seed)
        for _ in range(max_epochs):
            net.train()
            for batch in torch.randperm(len(x), generator=order).split(BATCH):
                loss, _ = _losses(net(x[batch]), y[batch], t[batch], m[batch], n_classes)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
            decay.step()
            net.eval()
            with torch.no_grad():
                out = net(x)
                loss, frame_loss = _losses(out, y, t, m, n_classes)
            history["loss"].append(float(loss))
            history["accuracy"].append(float((out[:, :n_classes].argmax(1) == y).double().mean()))
            history["frame_mse"].append(float(frame_loss))
            if history["loss"][-1] < loss_goal:
                break
    epochs = len(history["loss"])
    stopped = (f"loss below {loss_goal:g}" if history["loss"][-1] < loss_goal
               else f"{max_epochs} epochs")
    training = {"seed": seed, "plans": len(plans), "samples": len(x), "epochs": epochs,
                "max_epochs": max_epochs, "loss_goal": loss_goal, "stopped": stopped,
                "loss": history["loss"][-1], "accuracy": history["accuracy"][-1],
                "frame_mse": history["frame_mse"][-1], "batch": BATCH,
                "learning_rate": LEARNING_RATE, "decay": DECAY,
                "seconds": time.perf_counter() - t0,
                "history": history}
    return Policy(cell, kind, net, scaling, hidden, training, dict(provenance or {}))


# -- files --------------------------------------------------------------------------------------
def _member_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


def _read(path: Path) -> tuple[bytes, bytes]:
    """The header's and the weights' bytes of the policy file ``path``."""
    if not path.is_file():
        raise SkillcellError("no such policy file", path=path)
    if path.stat().st_size > MAX_BYTES:
        raise SkillcellError(f"policy file is larger than {MAX_BYTES} bytes", path=path)
    try:
        with zipfile.ZipFile(path) as z:
            return tuple(z.read(name) for name in (HEADER, WEIGHTS))
    except KeyError as e:
        raise SkillcellError(f"not a policy file: {e.args[0]}", path=path) from None
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, EOFError, OSError,
            ValueError) as e:
        raise SkillcellError(f"not a policy file: not a zip file, truncated or corrupt ({e})",
                             path=path) from None


def _header(path: Path, blob: bytes) -> dict[str, Any]:
    header = parse_json(blob, path, HEADER)
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise SkillcellError(f"not a policy file (format should be {FORMAT!r})", path=path,
                             field="/format",
                             value=header.get("format") if isinstance(header, dict) else None)
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise SkillcellError(f"format version {version} is not supported: this skillcell "
                             f"{__version__} reads version {FORMAT_VERSION}", path=path,
                             field="/format_version", value=version)
    validate(header, "policy", path=path, what=f"{HEADER} does not match its schema:")
    return header


def _expect(path: Path, field: str, got: Any, wanted: Any, what: str) -> None:
    if got != wanted:
        raise SkillcellError(f"expected {what} {wanted!r}", path=path, field=field, value=got)


def load_policy(path: str | Path, cell: Cell, kind: str) -> Policy:
    """Read a policy of ``kind`` trained for ``cell``; refuses a missing, truncated or altered
    file, another format, version, kind or cell, classes, objects or free parameters other than
    the cell's, and weights that disagree with the header, naming the field."""
    path = Path(path)
    blob, weights = _read(path)
    h = _header(path, blob)
    f = Features(cell)
    _expect(path, "/kind", h["kind"], kind, "a policy of kind")
    _expect(path, "/cell", h["cell"], cell.name, "a policy for cell")
    _expect(path, "/classes", h["classes"], list(f.classes), "the cell's skills and the end")
    _expect(path, "/previous", h["previous"], list(f.previous), "the start and the cell's skills")
    _expect(path, "/objects", h["objects"], list(f.objects), "the cell's objects")
    _expect(path, "/slots", [(s["skill"], s["param"], s["start"]) for s in h["slots"]],
            [(s.skill, s.param, s.start) for s in f.slots], "the cell's free parameters")
    net = h["network"]
    _expect(path, "/network/inputs", net["inputs"], input_dim(f, kind), "inputs")
    _expect(path, "/network/outputs", net["outputs"], f.outputs, "outputs")
    _expect(path, "/network/memory", net["memory"], MEMORIES[kind], "a memory of")
    sizes = {"input_mean": f.state_dim + f.goal_dim, "input_scale": f.state_dim + f.goal_dim,
             "target_mean": f.params, "target_scale": f.params}
    for name, size in sizes.items():
        _expect(path, f"/scaling/{name}", len(h["scaling"][name]), size, "numbers:")
    scaling = Scaling(**{k: np.asarray(v, float) for k, v in h["scaling"].items()})
    if not (scaling.input_scale > 0).all() or not (scaling.target_scale > 0).all():
        raise SkillcellError("expected positive scales", path=path, field="/scaling")
    if hashlib.sha256(weights).hexdigest() != h["weights"]["sha256"]:
        raise SkillcellError(f"{WEIGHTS} does not match its checksum (altered or corrupt)",
                             path=path, field="/weights/sha256")
    model = NETWORKS[kind](net["inputs"], net["hidden"], net["outputs"])
    state = _state_dict(path, weights)
    wanted = {k: list(v.shape) for k, v in model.state_dict().items()}
    _expect(path, "/weights/tensors", h["weights"]["tensors"], wanted,
            f"the tensors of a {kind} of {net['hidden']} hidden units")
    _expect(path, "/weights/tensors", sorted(state), sorted(wanted), f"{WEIGHTS} to hold")
    for name, shape in wanted.items():
        tensor = state[name]
        got = list(tensor.shape) if isinstance(tensor, torch.Tensor) else None
        _expect(path, f"/weights/tensors/{name}", got, shape,
                f"{WEIGHTS} to hold a tensor of shape")
        if not torch.isfinite(tensor).all():
            raise SkillcellError("expected finite numbers", path=path,
                                 field=f"/weights/tensors/{name}")
    model.load_state_dict(state)
    return Policy(cell, kind, model, scaling, net["hidden"], h["training"], h["provenance"])


def _state_dict(path: Path, weights: bytes) -> dict[str, Any]:
    try:
        state = torch.load(io.BytesIO(weights), weights_only=True)
    except Exception as e:   # torch raises what its unpickler meets
        raise SkillcellError(f"{WEIGHTS} is not a torch state dict ({type(e).__name__}: {e})",
                             path=path, field="/weights") from None
    if not isinstance(state, Mapping):
        raise SkillcellError(f"{WEIGHTS} is not a torch state dict", path=path, field="/weights")
    return dict(state)
