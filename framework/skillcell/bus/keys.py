"""Key expressions of one cell's bus, all under ``skillcell/<cell>/`` (DESIGN.md):

=================  =========================================  =====================  ===========
key                what                                       from                   schema
=================  =========================================  =====================  ===========
state/observed     observed state, every control cycle        driver                 bus-state
cmd/joints         joint reference, every control cycle       kernel                 bus-joints
cmd/goal           a goal: object poses to reach              operator               bus-goal
cmd/stop           halt the arm now, drop the goal            operator               bus-command
cmd/pause          finish the skill under way, then wait      operator               bus-command
cmd/resume         go on after a pause                        operator               bus-command
cmd/teleop         end-effector twist and finger gap          teleop device          bus-teleop
cmd/demo           demonstration start, stop, discard marks   operator               bus-demo
events/<kind>      lifecycle events, refusals, errors         kernel, driver         bus-event
explain            each decision with alternatives, scores    kernel                 bus-explain
plan (query)       what the GTN would do next from now        kernel                 bus-plan
status (query)     the kernel's state, goal, driver           kernel                 bus-status
alive/kernel       liveliness token                           kernel
alive/driver/*/*   liveliness token: <name>/<zenoh session>   driver
=================  =========================================  =====================  ===========
"""

from __future__ import annotations

from dataclasses import dataclass

COMMANDS = ("goal", "stop", "pause", "resume", "joints", "teleop", "demo")
ROOT = "skillcell"


@dataclass(frozen=True)
class Keys:
    """The key expressions of cell ``cell``."""

    cell: str

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.cell}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state/observed"

    def cmd(self, name: str) -> str:
        return f"{self.prefix}/cmd/{name}"

    @property
    def commands(self) -> str:
        return f"{self.prefix}/cmd/**"

    def event(self, kind: str) -> str:
        return f"{self.prefix}/events/{kind}"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events/**"

    @property
    def explain(self) -> str:
        return f"{self.prefix}/explain"

    @property
    def plan(self) -> str:
        return f"{self.prefix}/plan"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def alive_kernel(self) -> str:
        return f"{self.prefix}/alive/kernel"

    def alive_driver(self, name: str, session: str) -> str:
        """The token of driver ``name`` whose zenoh session id is ``session``."""
        return f"{self.prefix}/alive/driver/{name}/{session}"

    @property
    def alive_drivers(self) -> str:
        return f"{self.prefix}/alive/driver/*/*"

    def driver_of(self, token: str) -> tuple[str, str]:
        """``(name, session id)`` of a driver's token key."""
        name, session = self.relative(token).split("/")[2:4]
        return name, session

    def relative(self, key: str) -> str:
        """``key`` without the cell's prefix (``cmd/goal``), or ``key`` itself if not under it."""
        head = self.prefix + "/"
        return key[len(head):] if key.startswith(head) else key

    def schema_of(self, key: str) -> str | None:
        """The schema of what is published on ``key``, or ``None`` if the key is not the cell's."""
        rel = self.relative(key)
        if rel == "state/observed":
            return "bus-state"
        if rel == "cmd/joints":
            return "bus-joints"
        if rel == "cmd/goal":
            return "bus-goal"
        if rel in ("cmd/stop", "cmd/pause", "cmd/resume"):
            return "bus-command"
        if rel in ("cmd/teleop", "cmd/demo"):
            return f"bus-{rel.removeprefix('cmd/')}"
        if rel.startswith("events/") and rel.count("/") == 1:
            return "bus-event"
        if rel == "explain":
            return "bus-explain"
        return None
