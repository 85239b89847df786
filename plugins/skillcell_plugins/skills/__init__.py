"""The built-in skill plugins: the learned bundles of every skill of the shipped cells, one
package per cell (``skillcell_plugins.skills.<cell>``), each bundle registered under the entry
point group ``skillcell.skills`` as ``<cell>.<skill>``, exactly as an integrator registers theirs.

Rebuilt from the shipped recordings by ``python tools/build_skill_plugins.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def bundles_in(package_file: str) -> Callable[[str], Path]:
    """A module ``__getattr__`` that gives the bundle directory of a skill beside ``package_file``,
    so the entry point ``package:Skill`` names the bundle ``package/Skill/``."""
    here = Path(package_file).resolve().parent

    def bundle(name: str) -> Path:
        path = here / name
        if name.startswith("_") or not (path / "skill.json").is_file():
            raise AttributeError(f"no skill bundle {name!r} in {here}")
        return path

    return bundle
