"""Finding plugins through their entry points (the groups of DESIGN.md).

Built-in plugins are found exactly as an integrator's: by the entry points their distribution
declares. A missing or broken plugin is reported with its group, name, distribution and error.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver
from skillcell.skills.bundle import SkillBundle, load_bundle

DRIVERS = "skillcell.drivers"
PLANNERS = "skillcell.planners"
SKILLS = "skillcell.skills"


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


def skill_names() -> list[str]:
    """The names of the skill plugins installed (entry point group ``skillcell.skills``)."""
    return sorted(entry_points(group=SKILLS).names)


def load_skill(name: str | Path, *, cell: str | None = None) -> SkillBundle:
    """A skill bundle: ``name`` is a bundle directory, an installed skill plugin
    (``<cell>.<skill>``), or with ``cell`` just the skill. A skill plugin's entry point refers to
    a bundle directory (a path), to a :class:`SkillBundle`, or to a callable giving either."""
    if isinstance(name, Path) or Path(name).exists() or "/" in name:
        return load_bundle(name)   # a path: its own errors say what is wrong with it
    installed = entry_points(group=SKILLS).names
    key = f"{cell}.{name}" if cell is not None and f"{cell}.{name}" in installed else str(name)
    found = load(SKILLS, key)
    if callable(found) and not isinstance(found, SkillBundle):
        found = found()
    if isinstance(found, SkillBundle):
        return found
    if isinstance(found, str | Path):
        return load_bundle(found)
    raise SkillcellError(f"skill plugin {key!r} refers to a {type(found).__name__}; expected a bundle "
                         "directory (a path), a SkillBundle or a callable giving one")


def load_planner(cell: Cell, role: str, bundles: Mapping[str, SkillBundle], **options: Any) -> Any:
    """The planner ``cell.planner.<role>`` (``"search"`` or ``"online"``) made for ``cell``."""
    name = getattr(cell.planner, role)
    try:
        factory = load(PLANNERS, name)
    except SkillcellError as e:
        raise SkillcellError(e.message, path=cell.path, field=f"/planner/{role}", value=name) from None
    return factory(cell, bundles, **options)
