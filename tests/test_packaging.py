"""Packaging that cannot drift: every import package folder of the checkout is a package of the
distribution (a wheel left out ``skillcell.bus``, so every bus command failed once installed).
setup.py finds the packages in framework/ and plugins/; a folder of Python files that it would
not find (one without ``__init__.py``) fails here rather than in an installed wheel."""

from __future__ import annotations

import runpy
from pathlib import Path

import setuptools

ROOT = Path(__file__).resolve().parents[1]


def distribution(monkeypatch) -> dict:
    """The keyword arguments setup.py gives ``setuptools.setup``."""
    given = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: given.update(kwargs))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"))
    return given


def folder_of(package: str, package_dir: dict[str, str]) -> Path:
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in package_dir:
            return ROOT / package_dir[prefix] / Path(*parts[n:])
    return ROOT / Path(*parts)


def test_every_package_folder_is_a_package_of_the_distribution(monkeypatch):
    setup = distribution(monkeypatch)
    shipped = {folder_of(name, setup["package_dir"]): name for name in setup["packages"]}
    folders = {path.parent for top in ("framework", "plugins") for path in (ROOT / top).rglob("*.py")
               if "__pycache__" not in path.parts}
    missing = sorted(str(folder.relative_to(ROOT)) for folder in folders - set(shipped))
    assert not missing, f"setup.py does not find the packages in {missing} (no __init__.py?)"
    assert shipped[ROOT / "framework" / "skillcell"] == "skillcell"
    assert shipped[ROOT / "plugins" / "skillcell_plugins"] == "skillcell_plugins"
    assert shipped[ROOT / "schemas"] == "skillcell.schemas"
    assert shipped[ROOT / "cells"] == "skillcell.cells"
    assert all(folder.is_dir() for folder in shipped), "a package of setup.py names no folder"
