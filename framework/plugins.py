"""Finding plugins through their entry points (the groups of DESIGN.md).

Built-in plugins are found exactly as an integrator's: by the entry points their distribution
declares. A missing or broken plugin is reported with its group, name, distribution and error.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver

DRIVERS = "skillcell.drivers"


def entry_point(group: str, name: str) -> EntryPoint:
    """The entry point ``name`` of ``group``; raises :class:`SkillcellError` listing what exists."""
    found = entry_points(group=group)
    if name not in found.names:
        known = ", ".join(sorted(found.names)) or "none installed"
        raise SkillcellError(f"no plugin {name!r} in entry point group {group} (installed: {known})")
    return found[name]


def load(group: str, name: str) -> Any:
    """The object entry point ``name`` of ``group`` refers to, imported."""
    ep = entry_point(group, name)
    try:
        return ep.load()
    except Exception as e:   # a broken plugin: whatever it raises is reported, not fatal to the caller
        dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist else "an unknown distribution"
        raise SkillcellError(f"plugin {name!r} ({group}: {ep.value}, from {dist}) failed to load: "
                             f"{type(e).__name__}: {e}") from e


def load_driver(cell: Cell, **options: Any) -> Driver:
    """The device driver ``cell.driver.plugin`` made for ``cell``."""
    try:
        factory = load(DRIVERS, cell.driver.plugin)
    except SkillcellError as e:
        raise SkillcellError(e.message, path=cell.path, field="/driver/plugin",
                             value=cell.driver.plugin) from None
    try:
        return factory(cell, **options)
    except SkillcellError:
        raise
    except Exception as e:   # e.g. a GUI asked for where there is no display
        raise SkillcellError(f"driver {cell.driver.plugin!r} could not start: {type(e).__name__}: {e}",
                             path=cell.path, field="/driver") from e
