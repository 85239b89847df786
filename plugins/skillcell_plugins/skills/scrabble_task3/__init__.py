"""Skill bundles of the scrabble-task3 cell, learned from cells/demos/scrabble-task3.mcap (entry points
``skillcell.skills``: ``scrabble-task3.<skill>``)."""

from skillcell_plugins.skills import bundles_in

__getattr__ = bundles_in(__file__)
