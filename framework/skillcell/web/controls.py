"""The page's controls: goal (of a validation problem, or an object's pose), stop, pause and
resume, each sent on the bus as ``skillcell remote`` sends it, and only for a request that holds
the cell's token."""

from __future__ import annotations

import hmac
import math
import multiprocessing
import secrets
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any

from skillcell.bus.codec import decode
from skillcell.bus.remote import Remote
from skillcell.config import Cell
from skillcell.errors import SkillcellError

TOKEN_ENV = "SKILLCELL_WEB_TOKEN"
MAX_TOKEN = 256  # characters of a token
DRAW_S = 120.0  # s to draw a validation problem's goal


class Refused(SkillcellError):
    """A control the page may not have: ``status`` is the HTTP status it is answered with."""

    def __init__(self, message: str, status: int, **where: Any) -> None:
        self.status = status
        super().__init__(message, **where)


def _draw_goal(cell_path: str, index: int) -> dict[str, list[float]]:
    """The goal of validation problem ``index``, drawn on an emulated cell of its own (in a child
    process: the server itself never loads the simulator)."""
    from skillcell.config import load_cell
    from skillcell.operate import problem_goal

    goal = problem_goal(load_cell(cell_path), index)
    return {name: pose.tolist() for name, pose in goal.items()}


class ProblemGoals:
    """Validation problems' goals, each drawn once in a child process and kept."""

    def __init__(self, cell_path: Path) -> None:
        self.cell_path = str(cell_path)
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._goals: dict[int, dict[str, list[float]]] = {}
        self._lock = threading.Lock()

    def goal(self, index: int) -> dict[str, list[float]]:
        with self._lock:
            if index not in self._goals:
                try:
                    self._goals[index] = self._pool.submit(
                        _draw_goal, self.cell_path, index
                    ).result(DRAW_S)
                except FutureTimeout:
                    raise Refused(
                        f"validation problem {index} not drawn within {DRAW_S:g} s",
                        503,
                        field="/problem",
                        value=index,
                    ) from None
            return self._goals[index]

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


def pose_goal(cell: Cell, pose: dict[str, Any]) -> dict[str, list[float]]:
    """The goal of a ``pose`` control (``web-control``'s ``pose``, already schema-checked): the
    object at ``x, y, z`` (m, world) in its ``stance`` turned by ``yaw_deg`` about world z. Raises
    :class:`Refused` (400) naming the field for an object or stance the cell does not have or a
    position outside its workspace (``teleop.workspace``)."""
    name = pose["object"]
    if name not in cell.objects:
        raise Refused(f"the cell has no such object (it has {', '.join(cell.objects)})", 400,
                      field="/pose/object", value=name)
    spec = cell.objects[name]
    if pose["stance"] not in spec.stances:
        raise Refused(f"{name} has no such stance (it has {', '.join(spec.stances)})", 400,
                      field="/pose/stance", value=pose["stance"])
    for axis, (low, high) in zip("xyz", cell.teleop.workspace.tolist(), strict=True):
        if not low <= pose[axis] <= high:
            raise Refused(f"outside the cell's workspace: {axis} from {low:.3f} to {high:.3f} m",
                          400, field=f"/pose/{axis}", value=pose[axis])
    orientation = spec.orientation(pose["stance"], math.radians(pose["yaw_deg"]))
    return {name: [pose["x"], pose["y"], pose["z"], *orientation.tolist()]}


def cell_token(environ: dict[str, str]) -> tuple[str, bool]:
    """The token from ``SKILLCELL_WEB_TOKEN``, or a new random one: ``(token, generated)``."""
    token = environ.get(TOKEN_ENV, "")
    if not token:
        return secrets.token_urlsafe(18), True
    if len(token) > MAX_TOKEN or not token.isprintable():
        raise SkillcellError(
            f"the token must be at most {MAX_TOKEN} printable characters", field=TOKEN_ENV
        )
    return token, False


class Controls:
    """Commands from the page on ``remote``, for requests that hold ``token``."""

    def __init__(self, remote: Remote, token: str, goals: ProblemGoals) -> None:
        self.remote, self.goals = remote, goals
        self._token = token.encode()

    def act(self, body: bytes, token: str | None) -> dict[str, Any]:
        """Check the token, then the request (``schemas/web-control.schema.json``), then send it;
        what was sent. Raises :class:`Refused` (nothing sent) or :class:`SkillcellError`."""
        if not token:
            raise Refused(
                "refused: this control needs the cell's token (enter it on the page)", 403
            )
        if not hmac.compare_digest(token.encode(errors="replace")[: MAX_TOKEN + 1], self._token):
            raise Refused("refused: the token is not the cell's", 403)
        request = decode(body, "web-control", "/api/control")
        action = request["action"]
        if action != "goal":
            self.remote.command(action, request.get("reason", "from the web page"))
            return {"sent": action, "operator": self.remote.operator}
        if ("problem" in request) == ("pose" in request):
            raise Refused("a goal needs either a validation problem or an object's pose", 400,
                          field="/problem")
        if "pose" in request:
            goal, name = pose_goal(self.remote.cell, request["pose"]), "pose"
        else:
            goal, name = self.goals.goal(request["problem"]), str(request["problem"])
        gid = self.remote.send_goal(goal, f"web-{name}-{secrets.token_hex(3)}")
        answer = {"problem": request["problem"]} if "problem" in request else {"objects": goal}
        return {"sent": "goal", "goal": gid, "operator": self.remote.operator, **answer}
