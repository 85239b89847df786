"""Which import packages the distribution holds; everything else is in pyproject.toml.

The packages are found, not listed: every package under framework/ (the import package
``skillcell`` at framework/skillcell/) and plugins/ (the built-in plugins ``skillcell_plugins`` at
plugins/skillcell_plugins/), a src-style layout inside each folder, so a new package folder cannot
be left out of a wheel. The top-level folders schemas/ and cells/ are shipped as the packages
``skillcell.schemas`` and ``skillcell.cells`` (package data, read through ``importlib.resources``):
pyproject.toml's ``[tool.setuptools.packages.find]`` cannot add a package from outside its
``where`` folders, hence this file.
"""

from setuptools import find_packages, setup

ROOTS = ("framework", "plugins")
DATA = {"skillcell.schemas": "schemas", "skillcell.cells": "cells"}

found = {root: sorted(find_packages(root)) for root in ROOTS}
setup(
    packages=[name for names in found.values() for name in names] + list(DATA),
    package_dir={**{name: f"{root}/{name}" for root, names in found.items() for name in names
                    if "." not in name}, **DATA},
)
