"""Skill bundles of the assembly cell, learned from cells/demos/assembly.mcap (entry points
``skillcell.skills``: ``assembly.<skill>``)."""

from skillcell_plugins.skills import bundles_in

__getattr__ = bundles_in(__file__)
