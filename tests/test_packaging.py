"""Packaging that cannot drift: every import package folder of the checkout is a package of the
distribution (a wheel left out ``skillcell.bus``, so every bus command failed once installed)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_a_package_of_the_distribution():
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {}
    for name, folder in setup["package-dir"].items():
        for init in sorted((ROOT / folder).rglob("__init__.py")):
            relative = init.parent.relative_to(ROOT / folder).parts
            folders[".".join((name, *relative))] = init.parent
    missing = sorted(set(folders) - set(setup["packages"]))
    assert not missing, f"pyproject.toml [tool.setuptools] packages leaves out {missing}"
