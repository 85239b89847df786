"""A teleoperation device's side of the bus: twists and finger gaps on ``cmd/teleop``
(``schemas/bus-teleop.schema.json``) and demonstration marks on ``cmd/demo``
(``schemas/bus-demo.schema.json``), validated before they go out. A device publishes a twist at
up to the control rate while it moves and nothing when it stops: the driver holds the arm at
its dead-man timeout (``teleop.timeout`` in the cell config). :class:`Keyboard` maps a
terminal's keys to it (``skillcell teleop``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import zenoh

from skillcell.bus.codec import encode
from skillcell.bus.keys import Keys
from skillcell.config import Cell

KEY_HOLD_S = 0.6      # s a key's twist lasts (a terminal repeats a held key after ~0.5 s)
PUBLISH_HZ = 50.0     # twists per second while a key is held


class TeleopClient:
    """Publishes on ``cell``'s bus from ``session`` as ``operator`` (default: the cell's first
    operator, if it names any)."""

    def __init__(self, cell: Cell, session: zenoh.Session, operator: str | None = None) -> None:
        self.cell, self.keys = cell, Keys(cell.name)
        self.operator = operator or (cell.bus.operators[0] if cell.bus.operators else None)
        self._teleop = session.declare_publisher(self.keys.cmd("teleop"))
        self._demo = session.declare_publisher(self.keys.cmd("demo"))
        self.seq = 0

    def twist(self, linear: Sequence[float] = (0, 0, 0), angular: Sequence[float] = (0, 0, 0),
              frame: str = "world", gripper: float | None = None) -> None:
        """One twist: ``linear`` m/s, ``angular`` rad/s in ``frame`` (world, base, ee), and the
        finger gap to go to (m; ``None``: the one last commanded)."""
        m = {"seq": self.seq, "frame": frame, "linear": [float(v) for v in linear],
             "angular": [float(v) for v in angular], **self._who()}
        if gripper is not None:
            m["gripper"] = float(gripper)
        self._teleop.put(encode(m, "bus-teleop"))
        self.seq += 1

    def mark(self, mark: str, free: dict[str, list[float]] | None = None,
             reason: str | None = None) -> None:
        """A demonstration mark: ``start`` (with values of free parameters), ``stop``,
        ``discard`` (with a reason)."""
        m = {"mark": mark, **self._who(), **({"free": free} if free else {}),
             **({"reason": reason} if reason else {})}
        self._demo.put(encode(m, "bus-demo"))

    def _who(self) -> dict[str, str]:
        return {"operator": self.operator} if self.operator else {}

    def close(self) -> None:
        self._teleop.undeclare()
        self._demo.undeclare()


KEYS = {   # key -> (axis 0-5 of the twist, sign): x y z linear, then about x y z
    "w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "r": (2, 1), "f": (2, -1),
    "u": (3, 1), "o": (3, -1), "i": (4, 1), "k": (4, -1), "j": (5, 1), "l": (5, -1)}
HELP = """keys: w/s a/d r/f move along x y z; u/o i/k j/l turn about x y z; space stop;
g open/close the gripper; t world/end-effector frame; +/- faster/slower;
1 start, 2 stop, 3 discard a demonstration (skillcell demos record); q quit"""


class Keyboard:
    """Turns key presses into :class:`TeleopClient` twists at ``PUBLISH_HZ``: a key's motion
    lasts ``KEY_HOLD_S`` after it, so a held key (repeated by the terminal) moves steadily;
    ``speed`` m/s and ``turn`` rad/s at full scale."""

    def __init__(self, client: TeleopClient, speed: float, turn: float,
                 gripper_max: float) -> None:
        self.client, self.speed, self.turn, self.gripper_max = client, speed, turn, gripper_max
        self.scale, self.frame, self.gripper = 0.5, "world", gripper_max
        self._axis: tuple[int, int] | None = None
        self._until = 0.0
        self._lock = threading.Lock()
        self.closed = threading.Event()

    def press(self, key: str) -> str | None:
        """Act on ``key``; what to tell the operator, if anything."""
        now = time.monotonic()
        with self._lock:
            if key in KEYS:
                self._axis, self._until = KEYS[key], now + KEY_HOLD_S
                return None
            if key == " ":
                self._axis = None
                return "stop"
            if key in "+-":
                self.scale = min(1.0, max(0.1, self.scale * (1.25 if key == "+" else 0.8)))
                return f"speed {self.scale:.0%}"
            if key == "t":
                self.frame = "ee" if self.frame == "world" else "world"
                return f"frame {self.frame}"
            if key == "g":
                self.gripper = 0.0 if self.gripper > 0 else self.gripper_max
                self.client.twist(frame=self.frame, gripper=self.gripper)
                return "gripper " + ("closing" if self.gripper == 0 else "opening")
        if key in "123":
            mark = {"1": "start", "2": "stop", "3": "discard"}[key]
            self.client.mark(mark)
            return f"demonstration {mark} sent"
        if key == "q":
            self.closed.set()
        return None

    def run(self) -> None:
        """Publish the held key's twist until :attr:`closed` (a thread's loop)."""
        while not self.closed.wait(1 / PUBLISH_HZ):
            with self._lock:
                if self._axis is None or time.monotonic() > self._until:
                    self._axis = None
                    continue
                axis, sign = self._axis
                twist = [0.0] * 6
                twist[axis] = sign * self.scale * (self.speed if axis < 3 else self.turn)
                frame, gripper = self.frame, self.gripper
            self.client.twist(twist[:3], twist[3:], frame, gripper)
