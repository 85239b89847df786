"""Finding plugins through their entry points (the groups of DESIGN.md).

Built-in plugins are found exactly as an integrator's: by the entry points their distribution
declares. A missing or broken plugin is reported with its group, name, distribution and error;
it never stops the others from loading (:func:`inventory`, :func:`load_hooks`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

import pluggy

from skillcell import hookspecs
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver
from skillcell.skills.bundle import SkillBundle, load_bundle

if TYPE_CHECKING:   # the planning layer, above this one, states the planner contract
    from skillcell.planning.planner import OnlinePlanner, Planner, SearchPlanner

DRIVERS = "skillcell.drivers"
PLANNERS = "skillcell.planners"
SKILLS = "skillcell.skills"
HOOKS = "skillcell.plugins"
GROUPS = (SKILLS, PLANNERS, DRIVERS, HOOKS)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PluginRecord:
    """One entry point found: where it comes from and whether it loads (``error`` if not)."""

    group: str
    name: str
    value: str
    distribution: str
    error: str | None = None

    @property
    def loaded(self) -> bool:
        return self.error is None

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "loaded": self.loaded}


def _distribution(ep: EntryPoint) -> str:
    return f"{ep.dist.name} {ep.dist.version}" if ep.dist else "an unknown distribution"


def _record(ep: EntryPoint, error: BaseException | None = None) -> PluginRecord:
    text = None if error is None else f"{type(error).__name__}: {error}"
    return PluginRecord(ep.group, ep.name, ep.value, _distribution(ep), text)


def inventory(groups: tuple[str, ...] = GROUPS) -> list[PluginRecord]:
    """Every installed entry point of ``groups``, each loaded on its own (a skill plugin's bundle
    is read and checked too), with the error of each that fails."""
    records = []
    for group in groups:
        for ep in sorted(entry_points(group=group), key=lambda e: e.name):
            try:
                if group == SKILLS:
                    load_skill(ep.name)
                else:
                    ep.load()
            except SkillcellError as e:   # load() has wrapped the plugin's own error
                cause = e.__cause__
                records.append(_record(ep, cause) if cause is not None else
                               PluginRecord(ep.group, ep.name, ep.value, _distribution(ep), e.message))
                continue
            except Exception as e:   # a broken plugin must not stop the others
                records.append(_record(ep, e))
                continue
            records.append(_record(ep))
    return records


class Hooks:
    """The lifecycle hook implementations (:mod:`skillcell.hookspecs`) of the ``skillcell.plugins``
    entry points, and of any object :meth:`register` is given. :meth:`call` runs each on its own:
    one that raises is logged with its plugin name and kept in :attr:`errors`, and the rest run."""

    def __init__(self) -> None:
        self.manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.manager.add_hookspecs(hookspecs)
        self.failed: list[PluginRecord] = []    # entry points that did not load
        self.errors: list[str] = []             # hook calls that raised

    def register(self, plugin: object, name: str | None = None) -> None:
        self.manager.register(plugin, name)

    def call(self, hook: str, **kwargs: Any) -> None:
        """Call every implementation of ``skillcell_<hook>`` with ``kwargs``."""
        caller = getattr(self.manager.hook, f"skillcell_{hook}")
        for impl in caller.get_hookimpls():
            try:
                impl.function(**{k: kwargs[k] for k in impl.argnames})
            except Exception as e:   # a broken hook must not stop the kernel or the other hooks
                text = f"hook skillcell_{hook} of plugin {impl.plugin_name!r} raised {type(e).__name__}: {e}"
                log.error(text)
                self.errors.append(text)


def load_hooks() -> Hooks:
    """The hook implementations installed (entry point group ``skillcell.plugins``); each entry
    point refers to a module or an object with ``@hookimpl`` functions. One that fails to load is
    logged and kept in ``Hooks.failed``; the others are registered."""
    hooks = Hooks()
    for ep in sorted(entry_points(group=HOOKS), key=lambda e: e.name):
        try:
            hooks.register(ep.load(), ep.name)
        except Exception as e:   # a broken plugin: reported, the rest load
            record = _record(ep, e)
            log.error("plugin %s (%s: %s, from %s) failed to load: %s",
                      ep.name, ep.group, ep.value, record.distribution, record.error)
            hooks.failed.append(record)
    return hooks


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
        raise SkillcellError(f"plugin {name!r} ({group}: {ep.value}, from {_distribution(ep)}) failed "
                             f"to load: {type(e).__name__}: {e}") from e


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


def load_skills(cell: Cell) -> dict[str, SkillBundle]:
    """skill name -> bundle, for every skill of ``cell``, from the installed skill plugins."""
    return {s: load_skill(s, cell=cell.name) for s in cell.skills}


@overload
def load_planner(cell: Cell, role: Literal["search"], bundles: Mapping[str, SkillBundle],
                 **options: Any) -> SearchPlanner: ...


@overload
def load_planner(cell: Cell, role: Literal["online"], bundles: Mapping[str, SkillBundle],
                 **options: Any) -> OnlinePlanner: ...


def load_planner(cell: Cell, role: str, bundles: Mapping[str, SkillBundle],
                 **options: Any) -> Planner:
    """The planner ``cell.planner.<role>`` (``"search"`` or ``"online"``) made for ``cell``
    (:mod:`skillcell.planning.planner` says what each role provides)."""
    name = getattr(cell.planner, role)
    try:
        factory = load(PLANNERS, name)
    except SkillcellError as e:
        raise SkillcellError(e.message, path=cell.path, field=f"/planner/{role}", value=name) from None
    return factory(cell, bundles, **options)
